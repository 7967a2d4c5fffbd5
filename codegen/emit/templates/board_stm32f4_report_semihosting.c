/* report.h over ARM semihosting ("Semihosting for AArch32 and AArch64", version 2): a BKPT 0xAB with
 * the operation in r0 and its argument in r1, served by the debugger or by QEMU
 * (`-semihosting-config enable=on,target=native`). */
#include <stdint.h>

#include "report.h"

#define SEMIHOSTING_SYS_OPEN 0x01UL  /* r1: {name, mode, name length}; returns a handle or -1 */
#define SEMIHOSTING_SYS_WRITE 0x05UL /* r1: {handle, buffer, length}; returns the bytes not written */
#define SEMIHOSTING_SYS_EXIT 0x18UL  /* r1: the reason code itself (AArch32) */
#define SEMIHOSTING_OPEN_MODE_W 4UL  /* fopen mode "w": ":tt" opened so is the host's stdout */
#define SEMIHOSTING_ADP_STOPPED_APPLICATION_EXIT 0x20026UL /* QEMU exits with status 0 */
#define SEMIHOSTING_ADP_STOPPED_RUNTIME_ERROR 0x20023UL    /* QEMU exits with status 1 */

static uint32_t console = UINT32_MAX; /* handle of ":tt", not opened yet */

static uint32_t semihosting_call(uint32_t operation, uintptr_t argument) {
    register uint32_t r0 __asm("r0") = operation;
    register uintptr_t r1 __asm("r1") = argument;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void report_start(unsigned long hclk_hz) {
    uint32_t block[3];
    (void)hclk_hz;
    block[0] = (uint32_t)(uintptr_t)":tt";
    block[1] = SEMIHOSTING_OPEN_MODE_W;
    block[2] = 3U;
    console = semihosting_call(SEMIHOSTING_SYS_OPEN, (uintptr_t)block);
}

/* SYS_WRITE on the console (SYS_WRITE0 would do without a handle, but QEMU sends it to its stderr,
 * among its own messages). */
void report_write(const char *text) {
    uint32_t block[3];
    uint32_t length = 0U;
    if (console == UINT32_MAX) report_start(0UL);
    while (text[length] != '\0') ++length;
    block[0] = console;
    block[1] = (uint32_t)(uintptr_t)text;
    block[2] = length;
    (void)semihosting_call(SEMIHOSTING_SYS_WRITE, (uintptr_t)block);
}

void report_exit(int status) {
    (void)semihosting_call(SEMIHOSTING_SYS_EXIT, status == 0 ? SEMIHOSTING_ADP_STOPPED_APPLICATION_EXIT
                                                             : SEMIHOSTING_ADP_STOPPED_RUNTIME_ERROR);
    for (;;) {
        __asm volatile("wfi");
    }
}
