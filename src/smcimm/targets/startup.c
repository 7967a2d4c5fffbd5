/* Bare-metal start-up for the MPS2 Cortex-M boards emulated by QEMU (mps2-an386, mps2-an500):
 * vector table, FPU enable, .data copied from flash to RAM, .bss zeroed, newlib's semihosting
 * (rdimon) handles opened, then main() and exit() (semihosting SYS_EXIT ends QEMU). */
#include <stdint.h>
#include <stdlib.h>

extern uint32_t __data_load, __data_start, __data_end, __bss_start, __bss_end, __stack_top;
extern void initialise_monitor_handles(void);
extern void __libc_init_array(void);
extern int main(void);

void Reset_Handler(void);
void Fault_Handler(void);

#define CPACR (*(volatile uint32_t *)0xE000ED88u)

/* Addresses as integers: ISO C has no conversion between object and function pointers. */
__attribute__((section(".vectors"), used)) static const uintptr_t vector_table[16] = {
    (uintptr_t)&__stack_top, /* initial main stack pointer */
    (uintptr_t)Reset_Handler,
    (uintptr_t)Fault_Handler, /* NMI */
    (uintptr_t)Fault_Handler, /* HardFault */
    (uintptr_t)Fault_Handler, /* MemManage */
    (uintptr_t)Fault_Handler, /* BusFault */
    (uintptr_t)Fault_Handler, /* UsageFault */
    0, 0, 0, 0,
    (uintptr_t)Fault_Handler, /* SVCall */
    (uintptr_t)Fault_Handler, /* DebugMonitor */
    0,
    (uintptr_t)Fault_Handler, /* PendSV */
    (uintptr_t)Fault_Handler, /* SysTick */
};

void Reset_Handler(void) {
    uint32_t *src, *dst;
    /* CP10 and CP11 full access: the FPU (bits 20-23 of CPACR); no FP instruction before this. */
    CPACR |= 0xFu << 20;
    __asm volatile("dsb\n\tisb" ::: "memory");
    for (src = &__data_load, dst = &__data_start; dst < &__data_end;) *dst++ = *src++;
    for (dst = &__bss_start; dst < &__bss_end;) *dst++ = 0u;
    initialise_monitor_handles();
    __libc_init_array();
    exit(main());
}

void Fault_Handler(void) {
    /* Semihosting SYS_EXIT with ADP_Stopped_RunTimeErrorUnknown: QEMU exits with status 1. */
    register uint32_t reason __asm("r0") = 0x18u;
    register uint32_t code __asm("r1") = 0x20023u;
    __asm volatile("bkpt 0xab" : : "r"(reason), "r"(code) : "memory");
    for (;;) {
    }
}

/* newlib's __libc_init_array calls _init when present; nothing to do here. */
void _init(void) {}
void _fini(void) {}
