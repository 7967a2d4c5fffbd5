#include "stack_paint.h"

#define STACK_PAINT_PATTERN 0xC5A5C5A5u
#define STACK_PAINT_WINDOW 16384u /* bytes; far more than one controller step uses */
#define STACK_PAINT_GAP 32u      /* bytes left unpainted below stack_paint's own frame */

extern uint32_t __stack_limit;
static uint32_t *painted_bottom;

__attribute__((noinline)) void stack_paint(void) {
    uint32_t *top = (uint32_t *)((stack_pointer() - STACK_PAINT_GAP) & ~(uintptr_t)3u);
    uint32_t *bottom = top - STACK_PAINT_WINDOW / 4u;
    volatile uint32_t *p;
    if (bottom < &__stack_limit) bottom = &__stack_limit;
    painted_bottom = bottom;
    for (p = bottom; p < (volatile uint32_t *)top; ++p) *p = STACK_PAINT_PATTERN;
}

__attribute__((noinline)) uint32_t stack_depth_below(uintptr_t sp) {
    const volatile uint32_t *p = painted_bottom;
    while ((uintptr_t)p < sp && *p == STACK_PAINT_PATTERN) ++p;
    return (uint32_t)(sp - (uintptr_t)p);
}
