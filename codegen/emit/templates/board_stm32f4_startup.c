/* Start-up of the STM32F405/407 board example: the vector table (the 16 Cortex-M4 entries and the
 * part's ${n_irq} interrupts, RM0090 table 61), and Reset_Handler: the FPU enabled through CPACR
 * (0xE000ED88) before any floating-point instruction, .data copied from flash to SRAM, .bss zeroed,
 * then main(). Every handler the program does not define is Default_Handler, which reports (report.h)
 * and stops (a weak alias: defining a function of the same name, as main.c does for
 * SysTick_Handler, replaces it). No C library initialisation: the example calls no stdio and has
 * no constructors. */
#include <stdint.h>

#include "registers.h"
#include "report.h"

/* Linker-script symbols (stm32f405.ld): addresses only. The sections' lengths are taken as
 * differences of addresses (integers), since ISO C compares pointers only within one object. */
extern uint32_t __data_load[], __data_start[], __data_end[], __bss_start[], __bss_end[], __stack_top[];
extern int main(void);

void Reset_Handler(void);
void Default_Handler(void);
void NMI_Handler(void) __attribute__((weak, alias("Default_Handler")));
void HardFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void MemManage_Handler(void) __attribute__((weak, alias("Default_Handler")));
void BusFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void UsageFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SVC_Handler(void) __attribute__((weak, alias("Default_Handler")));
void DebugMon_Handler(void) __attribute__((weak, alias("Default_Handler")));
void PendSV_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));
/* The peripherals' handlers under their CMSIS names (startup_stm32f40xx.s): a program that defines,
 * say, ADC_IRQHandler gets it called for IRQ 18 once it enables the interrupt in the NVIC. */
${irq_declarations}

#define N_IRQ ${n_irq}U

/* Addresses as integers: ISO C has no conversion between object and function pointers. The section
 * is placed first in flash (0x08000000), where the STM32F4 boots from (BOOT0 low), aliased at 0. */
__attribute__((section(".isr_vector"), used)) static const uintptr_t vector_table[16U + N_IRQ] = {
    (uintptr_t)__stack_top, /* initial main stack pointer */
    (uintptr_t)Reset_Handler,
    (uintptr_t)NMI_Handler,
    (uintptr_t)HardFault_Handler,
    (uintptr_t)MemManage_Handler,
    (uintptr_t)BusFault_Handler,
    (uintptr_t)UsageFault_Handler,
    0U, 0U, 0U, 0U, /* reserved */
    (uintptr_t)SVC_Handler,
    (uintptr_t)DebugMon_Handler,
    0U, /* reserved */
    (uintptr_t)PendSV_Handler,
    (uintptr_t)SysTick_Handler,
    /* IRQ 0 .. ${last_irq}: the peripherals' interrupts. */
${irq_entries}
};

void Reset_Handler(void) {
    const uintptr_t data_words = ((uintptr_t)__data_end - (uintptr_t)__data_start) / 4U;
    const uintptr_t bss_words = ((uintptr_t)__bss_end - (uintptr_t)__bss_start) / 4U;
    uintptr_t i;
    /* CP10 and CP11 full access (CPACR bits 20-23): the FPU. The compiler emits no FP instruction
     * before this (the function has no float), and DSB/ISB make the access take effect first. */
    SCB->CPACR |= SCB_CPACR_CP10_CP11_Msk;
    __asm volatile("dsb\n\tisb" ::: "memory");
    for (i = 0U; i < data_words; ++i) __data_start[i] = __data_load[i];
    for (i = 0U; i < bss_words; ++i) __bss_start[i] = 0U;
    (void)main();
    for (;;) {
        __asm volatile("wfi");
    }
}

void Default_Handler(void) {
    /* An unexpected exception (a fault, or an interrupt without a handler): say so and stop, with
     * QEMU's exit status 1. Without a debugger the BKPT locks the core up, which a watchdog resets. */
    report_write("board: unexpected exception (fault or unhandled interrupt)\n");
    report_exit(1);
}
