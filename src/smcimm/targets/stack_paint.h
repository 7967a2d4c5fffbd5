/* Stack painting: fill the unused stack below the caller with a pattern, run the code to measure,
 * then find the deepest word it overwrote. Measures what was written, so a frame's reserved but
 * never written bottom words are not seen (the static estimate from -fstack-usage covers them). */
#ifndef STACK_PAINT_H
#define STACK_PAINT_H
#include <stdint.h>

static inline uintptr_t stack_pointer(void) {
    uintptr_t sp;
    __asm volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

/* Paint the STACK_PAINT_WINDOW bytes below this function's own frame. */
void stack_paint(void);
/* Bytes between sp (read by the caller just before the measured call) and the deepest word
 * overwritten since the last stack_paint(). */
uint32_t stack_depth_below(uintptr_t sp);

#endif
