# Makefile fragment: the firmware files of the SMC-IMM controller and the flags they are checked with.
#   include path/to/generated/smcimm.mk
#   CFLAGS += $(SMCIMM_CFLAGS)      # or $(SMCIMM_F32_CFLAGS) for the single-precision API
#   firmware.elf: main.o $(SMCIMM_OBJECTS)    # or $(SMCIMM_F32_OBJECTS)
#   LDLIBS += $(SMCIMM_LDLIBS)
# The objects are built in $(SMCIMM_OBJECT_DIR) (default build/smcimm, relative to where make runs; set
# it before the include to move them), never beside the sources: generated/ holds only what the
# generator writes, so `python -m codegen --check` stays clean after a firmware build. (Not
# SMCIMM_BUILD_DIR: that environment variable is the Python runtime's library directory, and make
# would take it from the environment.)
# Double precision: @double_sources@ (declares @double_headers@). Single precision (FPUs without
# double, e.g. Cortex-M4F): @single_sources@ (declares @single_headers@). Each source is
# self-contained: no other generated file is compiled. @example@ is a host example (double).

SMCIMM_DIR := $(patsubst %/,%,$(dir $(lastword $(MAKEFILE_LIST))))
SMCIMM_SOURCES := $(SMCIMM_DIR)/@double_sources@
SMCIMM_HEADERS := $(SMCIMM_DIR)/@double_headers@
SMCIMM_F32_SOURCES := $(SMCIMM_DIR)/@single_sources@
SMCIMM_F32_HEADERS := $(SMCIMM_DIR)/@single_headers@
SMCIMM_STD := @std@
SMCIMM_WARNINGS := @warnings@
SMCIMM_F32_WARNINGS := @single_warnings@
SMCIMM_CFLAGS := $(SMCIMM_STD) $(SMCIMM_WARNINGS) -I$(SMCIMM_DIR)
SMCIMM_F32_CFLAGS := $(SMCIMM_STD) $(SMCIMM_F32_WARNINGS) -I$(SMCIMM_DIR)
# GCC: the flags (with -O2) that `python -m smcimm target` measures the step with; they change no result.
#   CFLAGS += $(SMCIMM_GCC_OPTFLAGS)
SMCIMM_GCC_OPTFLAGS := @gcc_optimisation@
SMCIMM_LDLIBS := -lm
SMCIMM_EXAMPLE := $(SMCIMM_DIR)/@example@
SMCIMM_OBJECT_DIR ?= build/smcimm
SMCIMM_OBJECTS := $(patsubst $(SMCIMM_DIR)/%.c,$(SMCIMM_OBJECT_DIR)/%.o,$(SMCIMM_SOURCES))
SMCIMM_F32_OBJECTS := $(patsubst $(SMCIMM_DIR)/%.c,$(SMCIMM_OBJECT_DIR)/%.o,$(SMCIMM_F32_SOURCES))
# make's built-in rule for C (the including Makefile's CC, CFLAGS, CPPFLAGS), into the build directory.
# A pattern rule, so the including Makefile's first target stays the default goal.
$(SMCIMM_OBJECT_DIR)/%.o: $(SMCIMM_DIR)/%.c $(SMCIMM_DIR)/%.h
	mkdir -p $(SMCIMM_OBJECT_DIR)
	$(COMPILE.c) $(OUTPUT_OPTION) $<
