#ifndef BOARD_SEMIHOSTING_H
#define BOARD_SEMIHOSTING_H
/* ARM semihosting (ARM "Semihosting for AArch32 and AArch64", version 2): the program's report goes to
 * the debugger's console (OpenOCD `arm semihosting enable`, pyOCD, J-Link) or to QEMU's stdout
 * (`-semihosting-config enable=on,target=native`). A BKPT 0xAB with the operation in r0 and its
 * argument in r1. Without a debugger attached, BKPT escalates to a HardFault: on a board that runs
 * stand-alone, replace board_print and board_exit (main.c) by a UART write and an idle loop. */
#include <stdint.h>

#define SEMIHOSTING_SYS_OPEN 0x01UL  /* r1: {name, mode, name length}; returns a handle or -1 */
#define SEMIHOSTING_SYS_WRITE 0x05UL /* r1: {handle, buffer, length}; returns the bytes not written */
#define SEMIHOSTING_OPEN_MODE_W 4UL  /* fopen mode "w": ":tt" opened so is the host's stdout */
#define SEMIHOSTING_SYS_EXIT 0x18UL   /* r1: the reason code itself (AArch32) */
#define SEMIHOSTING_ADP_STOPPED_APPLICATION_EXIT 0x20026UL /* QEMU exits with status 0 */
#define SEMIHOSTING_ADP_STOPPED_RUNTIME_ERROR 0x20023UL    /* QEMU exits with status 1 */

static inline uint32_t semihosting_call(uint32_t operation, uintptr_t argument) {
    register uint32_t r0 __asm("r0") = operation;
    register uintptr_t r1 __asm("r1") = argument;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

/* The text to the host's standard output: SYS_WRITE on the console ":tt" (SYS_WRITE0 would do
 * without a handle, but QEMU sends it to its stderr, among its own messages). */
static inline void semihosting_write(const char *text) {
    static uint32_t handle = UINT32_MAX; /* not opened yet */
    uint32_t block[3];
    uint32_t length = 0U;
    if (handle == UINT32_MAX) {
        block[0] = (uint32_t)(uintptr_t)":tt";
        block[1] = SEMIHOSTING_OPEN_MODE_W;
        block[2] = 3U;
        handle = semihosting_call(SEMIHOSTING_SYS_OPEN, (uintptr_t)block);
    }
    while (text[length] != '\0') ++length;
    block[0] = handle;
    block[1] = (uint32_t)(uintptr_t)text;
    block[2] = length;
    (void)semihosting_call(SEMIHOSTING_SYS_WRITE, (uintptr_t)block);
}

static inline void semihosting_exit(uint32_t reason) {
    (void)semihosting_call(SEMIHOSTING_SYS_EXIT, (uintptr_t)reason);
}

#endif /* BOARD_SEMIHOSTING_H */
