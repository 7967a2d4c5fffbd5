#ifndef BOARD_REPORT_H
#define BOARD_REPORT_H
/* Where the board example's text goes: one of two implementations is linked (CMake option
 * BOARD_REPORT):
 *
 *   report_semihosting.c  (default) ARM semihosting: the debugger's console (OpenOCD
 *                         `arm semihosting enable`, pyOCD, J-Link) or QEMU's stdout; report_exit
 *                         ends the session (QEMU exits with the status). Needs a debugger attached:
 *                         without one the first BKPT faults.
 *   report_uart.c         USART1 on PA9 (TX, AF7) at 115200 baud 8N1, for a board that runs stand-alone
 *                         (a USB-serial adapter on PA9); report_exit then idles for ever.
 *
 * Both are called outside the control interrupt only (main after the run, and the fault handler). */

/* report_start: once, before any report_write; hclk_hz: the core clock the clock set-up reached. */
void report_start(unsigned long hclk_hz);
/* text: NUL-terminated, '\n' ends a line. */
void report_write(const char *text);
/* status 0: the run passed its checks; 1: it did not, or a fault. Does not return. */
void report_exit(int status) __attribute__((noreturn));

#endif /* BOARD_REPORT_H */
