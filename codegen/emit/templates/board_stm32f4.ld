/* Linker script of the STM32F405/407 board example: 1 MB flash at 0x08000000 (the boot alias at 0),
 * 128 KB SRAM at 0x20000000 (SRAM1 112 KB + SRAM2 16 KB, contiguous) and the 64 KB core-coupled
 * memory at 0x10000000 (data bus only: no code, no DMA). Flash holds the vector table (first), code,
 * read-only data and the load image of .data; SRAM holds .data (copied by startup.c), .bss and,
 * at its top, the main stack (growing down, STACK_SIZE reserved below it). Sections named .ccmram
 * go to the CCM, uninitialised (startup.c neither copies nor zeroes them): a place for large
 * state that no DMA touches. Parts with more SRAM (STM32F42x/43x: 192 KB) change the RAM length. */
ENTRY(Reset_Handler)

STACK_SIZE = 0x2000;

MEMORY
{
    FLASH  (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM    (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
    CCMRAM (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

SECTIONS
{
    .isr_vector :
    {
        KEEP(*(.isr_vector))
        . = ALIGN(4);
    } > FLASH

    .text :
    {
        *(.text*)
        KEEP(*(.init))
        KEEP(*(.fini))
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > FLASH
    .ARM.exidx : { __exidx_start = .; *(.ARM.exidx* .gnu.linkonce.armexidx.*); __exidx_end = .; } > FLASH

    .data : ALIGN(4)
    {
        __data_start = .;
        *(.data*)
        . = ALIGN(4);
        __data_end = .;
    } > RAM AT > FLASH
    __data_load = LOADADDR(.data);

    .bss (NOLOAD) : ALIGN(4)
    {
        __bss_start = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        __bss_end = .;
    } > RAM

    .ccmram (NOLOAD) : ALIGN(4)
    {
        *(.ccmram*)
    } > CCMRAM

    . = ALIGN(8);
    end = .;
    PROVIDE(_end = .);
    __stack_top = ORIGIN(RAM) + LENGTH(RAM);
    __stack_limit = __stack_top - STACK_SIZE;
    ASSERT(end <= __stack_limit, "stm32f405.ld: .data and .bss overlap the stack")
}
