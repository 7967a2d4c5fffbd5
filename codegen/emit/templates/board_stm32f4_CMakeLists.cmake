# The STM32F405/407 board example: the single-precision SMC-IMM firmware (smcimm_f32 of
# ../../smcimm.cmake) in a SysTick control loop at @tick_hz@ Hz, timed by the DWT cycle counter.
#   cmake -S generated/board/stm32f4 -B build/board \
#         -DCMAKE_TOOLCHAIN_FILE=$PWD/generated/board/stm32f4/arm-none-eabi-cortex-m4f.cmake
#   cmake --build build/board          # build/board/smcimm_board.elf, .bin and .hex
#   -DBOARD_TICKS=N: steps before the report (default @default_ticks@; 0: run for ever)
#   -DBOARD_TICK_CLOCKS=N: the SysTick period in core clocks (default HCLK * T = @tick_clocks@)
#   -DBOARD_REPORT=semihosting|uart: where the report goes (report.h; default semihosting)
# Replace plant_sim.c (the simulated plant behind board_io.h) by the board's ADC/encoder read and
# actuator write. The build directory must lie outside generated/ (`python -m codegen --check`
# reports any file it does not write there).
cmake_minimum_required(VERSION 3.16)
project(smcimm_board LANGUAGES C)

if(NOT CMAKE_BUILD_TYPE)
  # -O2 -g: the optimisation `python -m smcimm target` measures with, and symbols for the debugger.
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "build type" FORCE)
endif()
set(BOARD_TICKS "@default_ticks@" CACHE STRING "control steps before the report (0: for ever)")
set(BOARD_TICK_CLOCKS "@tick_clocks@" CACHE STRING "SysTick period in core clocks (HCLK * T)")
set(BOARD_REPORT semihosting CACHE STRING "report: semihosting (a debugger, QEMU) or uart (USART1 TX, PA9)")
set_property(CACHE BOARD_REPORT PROPERTY STRINGS semihosting uart)
if(NOT BOARD_REPORT MATCHES "^(semihosting|uart)$")
  message(FATAL_ERROR "BOARD_REPORT: expected semihosting or uart, got '${BOARD_REPORT}'")
endif()

# newlib's libm, linked as -lm so that the compiler driver picks the multilib of the CPU flags (a
# path found by find_library would be one multilib for every CPU).
set(SMCIMM_LIBM m CACHE STRING "math library of the firmware")
include("${CMAKE_CURRENT_LIST_DIR}/../../smcimm.cmake")

set(BOARD_DIR "${CMAKE_CURRENT_LIST_DIR}")
set(BOARD_LINKER_SCRIPT "${BOARD_DIR}/stm32f405.ld")
add_executable(smcimm_board
  "${BOARD_DIR}/main.c"
  "${BOARD_DIR}/startup.c"
  "${BOARD_DIR}/plant_sim.c"
  "${BOARD_DIR}/report_${BOARD_REPORT}.c")
# The example is held to the single-precision firmware's warnings, as the generated sources are.
target_compile_options(smcimm_board PRIVATE ${SMCIMM_F32_WARNINGS})
if(CMAKE_C_COMPILER_ID STREQUAL "GNU")
  target_compile_options(smcimm_board PRIVATE ${SMCIMM_GCC_OPTIONS})
endif()
target_compile_definitions(smcimm_board PRIVATE
  BOARD_TICKS=${BOARD_TICKS}UL BOARD_TICK_CLOCKS=${BOARD_TICK_CLOCKS}UL)
target_include_directories(smcimm_board PRIVATE "${BOARD_DIR}" "${SMCIMM_DIR}")
set_target_properties(smcimm_board PROPERTIES
  C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF SUFFIX ".elf"
  LINK_DEPENDS "${BOARD_LINKER_SCRIPT}")
set(BOARD_IMAGE "$<TARGET_FILE_DIR:smcimm_board>/smcimm_board")
target_link_options(smcimm_board PRIVATE "-T${BOARD_LINKER_SCRIPT}" "-Wl,-Map=${BOARD_IMAGE}.map")
target_link_libraries(smcimm_board PRIVATE smcimm_f32)

# Images for a flasher (st-flash write smcimm_board.bin 0x08000000, or the .hex), and the sizes.
add_custom_command(TARGET smcimm_board POST_BUILD
  COMMAND ${CMAKE_OBJCOPY} -O binary $<TARGET_FILE:smcimm_board> ${BOARD_IMAGE}.bin
  COMMAND ${CMAKE_OBJCOPY} -O ihex $<TARGET_FILE:smcimm_board> ${BOARD_IMAGE}.hex
  COMMAND ${CMAKE_SIZE} $<TARGET_FILE:smcimm_board>
  VERBATIM)
