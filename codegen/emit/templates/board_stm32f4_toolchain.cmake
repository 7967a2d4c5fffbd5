# CMake toolchain file: GNU Arm Embedded (arm-none-eabi-gcc, newlib) for a Cortex-M4F with its
# single-precision FPU in hard-float ABI (STM32F4). Use:
#   cmake -S generated/board/stm32f4 -B build/board \
#         -DCMAKE_TOOLCHAIN_FILE=$PWD/generated/board/stm32f4/arm-none-eabi-cortex-m4f.cmake
# (an absolute path: CMake looks for a relative one in the build directory)
# The compiler is looked up on PATH (or set ARM_NONE_EABI_PREFIX to e.g. /opt/gcc-arm/bin/arm-none-eabi-).
# The CPU flags go into every compile and link line, so the driver picks newlib's matching multilib
# (thumb/v7e-m+fp/hard): -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard.

set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)

if(NOT DEFINED ARM_NONE_EABI_PREFIX)
  set(ARM_NONE_EABI_PREFIX arm-none-eabi-)
endif()
set(CMAKE_C_COMPILER ${ARM_NONE_EABI_PREFIX}gcc)
set(CMAKE_ASM_COMPILER ${ARM_NONE_EABI_PREFIX}gcc)
set(CMAKE_OBJCOPY ${ARM_NONE_EABI_PREFIX}objcopy CACHE FILEPATH "objcopy of the toolchain")
set(CMAKE_SIZE ${ARM_NONE_EABI_PREFIX}size CACHE FILEPATH "size of the toolchain")

set(SMCIMM_CPU_FLAGS "-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard")
set(CMAKE_C_FLAGS_INIT "${SMCIMM_CPU_FLAGS} -ffunction-sections -fdata-sections")
set(CMAKE_ASM_FLAGS_INIT "${SMCIMM_CPU_FLAGS}")
# No crt0 (the example's startup.c is the reset handler); newlib-nano for the few libc/libm calls;
# unreferenced sections dropped.
set(CMAKE_EXE_LINKER_FLAGS_INIT "${SMCIMM_CPU_FLAGS} -nostartfiles --specs=nano.specs -Wl,--gc-sections")

# A bare-metal compiler cannot link a test program without a linker script: CMake's compiler check
# builds a static library instead.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

# Libraries and headers come from the cross toolchain, never from the build host (smcimm.cmake's
# find_library(m) must not pick the host's libm); programs (cmake itself, python) from the host.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
