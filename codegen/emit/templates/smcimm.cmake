# CMake fragment: the firmware files of the SMC-IMM controller as two static libraries.
#   include(path/to/generated/smcimm.cmake)
#   target_link_libraries(firmware PRIVATE smcimm)        # double precision
#   target_link_libraries(firmware PRIVATE smcimm_f32)    # single precision (e.g. Cortex-M4F)
# Double: @double_sources@ (declares @double_headers@); single: @single_sources@ (declares
# @single_headers@). Each source is self-contained: no other generated file is compiled. The
# warning flags are the ones the generator checks (GCC and Clang spelling); @std@ is C_STANDARD 99
# without extensions below.

set(SMCIMM_DIR "${CMAKE_CURRENT_LIST_DIR}")
set(SMCIMM_SOURCES "${SMCIMM_DIR}/@double_sources@")
set(SMCIMM_F32_SOURCES "${SMCIMM_DIR}/@single_sources@")
set(SMCIMM_WARNINGS @warnings@)
set(SMCIMM_F32_WARNINGS @single_warnings@)
# With GCC, the flags (besides -O2) that `python -m smcimm target` measures the step with; they
# change no result.
set(SMCIMM_GCC_OPTIONS @gcc_optimisation@)
set(SMCIMM_EXAMPLE "${SMCIMM_DIR}/@example@")

foreach(smcimm_variant IN ITEMS smcimm smcimm_f32)
  if(NOT TARGET ${smcimm_variant})
    if(smcimm_variant STREQUAL "smcimm")
      add_library(${smcimm_variant} STATIC ${SMCIMM_SOURCES})
      target_compile_options(${smcimm_variant} PRIVATE ${SMCIMM_WARNINGS})
    else()
      add_library(${smcimm_variant} STATIC ${SMCIMM_F32_SOURCES})
      target_compile_options(${smcimm_variant} PRIVATE ${SMCIMM_F32_WARNINGS})
    endif()
    if(CMAKE_C_COMPILER_ID STREQUAL "GNU")
      target_compile_options(${smcimm_variant} PRIVATE ${SMCIMM_GCC_OPTIONS})
    endif()
    target_include_directories(${smcimm_variant} PUBLIC "${SMCIMM_DIR}")
    set_target_properties(${smcimm_variant} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
    find_library(SMCIMM_LIBM m)
    if(SMCIMM_LIBM)
      target_link_libraries(${smcimm_variant} PUBLIC ${SMCIMM_LIBM})
    endif()
  endif()
endforeach()
