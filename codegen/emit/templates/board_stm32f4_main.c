/* Board example: the SMC-IMM controller (single-precision firmware API, ${header}) as a
 * SysTick-driven control loop at 1/T = ${tick_hz} Hz on an STM32F405/407 (Cortex-M4F, 168 MHz), each step
 * timed by the DWT cycle counter.
 *
 * main() sets the clock (168 MHz from the 16 MHz HSI through the PLL, 5 flash wait states with the
 * ART accelerator), enables and probes the DWT cycle counter, initialises the controller and the
 * board's I/O (board_io.h: the measurement and actuator seams, here a simulated plant), starts SysTick
 * and sleeps. SysTick_Handler is the control interrupt: read z_k, one ${api}_imm_step, write u_k,
 * and record the step's cycles, the whole handler's cycles and whether the next tick arrived before
 * the handler finished (an overrun: SysTick pending again at its end). After BOARD_TICKS steps
 * (default ${default_ticks}; -DBOARD_TICKS=N, 0 for ever) SysTick stops and main reports (report.h:
 * semihosting or a UART), one "key=value ..." line per measurement, and exits.
 *
 * Cycles: DWT->CYCCNT counts core clock cycles, so "step_cycles" is what the controller costs on
 * this silicon at this clock and these wait states (the budget is one tick, HCLK * T = ${tick_clocks}
 * cycles at 168 MHz). Where CYCCNT is absent (Cortex-M0/M0+, CTRL.NOCYCCNT) or does not advance (an
 * emulator: QEMU models no cycles), the report says so and gives no cycle numbers; "step_systick"
 * still measures the step in SysTick clocks (HCLK, from SysTick->VAL), which on QEMU follow QEMU's
 * virtual clock, not the silicon's cycles. */
#include <math.h>
#include <stdint.h>

#include "board_io.h"
#include "registers.h"
#include "report.h"
#include "${header}"

#ifndef BOARD_TICKS
#define BOARD_TICKS ${default_ticks}UL
#endif
/* HCLK after clock_init [Hz]: the SysTick reload and the budget assume it. */
#define BOARD_HCLK_HZ 168000000UL
#define BOARD_HSI_HZ 16000000UL /* the reset clock, where clock_init fails */
#define BOARD_TICK_HZ (BOARD_HCLK_HZ / BOARD_TICK_CLOCKS) /* 1/T, rounded down (reported only) */
/* The SysTick period in core clocks, the budget of one step: HCLK * T (-DBOARD_TICK_CLOCKS=N for
 * another period, e.g. to see overruns; at most 2^24). */
#ifndef BOARD_TICK_CLOCKS
#define BOARD_TICK_CLOCKS ${tick_clocks}UL
#endif
#define BOARD_SAMPLE_TIME ${sample_time_f} /* T [s] */
/* Polls of a clock-ready flag before clock_init gives up (a locked PLL takes about 100 us, under
 * 2,000 polls at 16 MHz). */
#define BOARD_CLOCK_POLLS 100000UL

typedef struct {
    uint32_t n;   /* samples */
    uint32_t min; /* smallest sample */
    uint32_t max; /* largest sample */
    uint64_t sum; /* sum of the samples (mean = sum / n) */
} board_stat;

typedef enum { DWT_COUNTING, DWT_NOT_COUNTING, DWT_ABSENT } board_dwt;

static ${api}_imm_state controller;
static board_stat step_cycles, isr_cycles, step_systick, tick_latency;
static volatile uint32_t steps_done;
static volatile uint32_t overruns, step_errors, nonfinite_u, systick_unmeasured;
static volatile float u_last;
/* FNV-1a over the bits of every u_k: one number that a host build of the same loop reproduces only
 * if every step's arithmetic is the same (tests/targets/test_board.py compares them). */
static volatile uint32_t u_hash = 2166136261UL;
static volatile int finished;

/* The control interrupt: startup.c's vector table names it (a weak default there, this definition
 * replaces it). */
void SysTick_Handler(void);

static void stat_add(board_stat *s, uint32_t sample) {
    if (s->n == 0U || sample < s->min) s->min = sample;
    if (s->n == 0U || sample > s->max) s->max = sample;
    s->sum += sample;
    s->n += 1U;
}

static uint32_t fnv1a(uint32_t hash, float value) {
    union {
        float f;
        uint32_t u;
    } bits;
    int i;
    bits.f = value;
    for (i = 0; i < 4; ++i) hash = (hash ^ ((bits.u >> (8 * i)) & 0xFFU)) * 16777619UL;
    return hash;
}

/* The desired state at step k, the ramp of example_main.c: 0.07 m + 0.01 m/s * t. */
static void desired(uint32_t k, float xd[3]) {
    xd[0] = 0.07f + 0.01f * ((float)k * BOARD_SAMPLE_TIME);
    xd[1] = 0.01f;
    xd[2] = 0.0f;
}

/* 168 MHz from the HSI (16 MHz, on every board, no crystal assumed): PLL M = 16, N = 336, P = 2
 * (VCO 336 MHz), Q = 7 (48 MHz for USB); AHB /1, APB1 /4 (42 MHz), APB2 /2 (84 MHz); flash 5 wait
 * states with prefetch and the ART caches, set before the clock rises (RM0090 3.5.1: 5 WS at
 * 150-168 MHz and 2.7-3.6 V). The F405/407 come out of reset in voltage scale 1, which 168 MHz
 * needs. Returns 1 when the PLL is the system clock, 0 when a ready flag never came (QEMU models no
 * RCC: there the core runs at its fixed 168 MHz anyway; on silicon the clock stays at 16 MHz and
 * the loop runs at 16/168 of its rate: the report says so). */
static int clock_init(void) {
    uint32_t polls;
    FLASH->ACR = (FLASH->ACR & ~FLASH_ACR_LATENCY_Msk) | 5UL | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN
                 | FLASH_ACR_DCEN;
    /* PLLM [5:0], PLLN [14:6], PLLP [17:16] (00: /2), PLLSRC [22] (0: HSI), PLLQ [27:24]; the
     * reserved bits keep their reset value, as RM0090 7.3.2 asks. */
    RCC->PLLCFGR = (RCC->PLLCFGR & ~0x0F437FFFUL) | 16UL | (336UL << 6) | (7UL << 24); /* PLLP, PLLSRC 0 */
    /* HPRE [7:4] = 0 (/1), PPRE1 [12:10] = 101 (/4), PPRE2 [15:13] = 100 (/2). */
    RCC->CFGR = (RCC->CFGR & ~0xFCF0UL) | (5UL << 10) | (4UL << 13);
    RCC->CR |= RCC_CR_PLLON;
    for (polls = 0U; (RCC->CR & RCC_CR_PLLRDY) == 0U; ++polls)
        if (polls == BOARD_CLOCK_POLLS) return 0;
    RCC->CFGR = (RCC->CFGR & ~0x3UL) | RCC_CFGR_SW_PLL;
    for (polls = 0U; (RCC->CFGR & RCC_CFGR_SWS_Msk) != RCC_CFGR_SWS_PLL; ++polls)
        if (polls == BOARD_CLOCK_POLLS) return 0;
    return 1;
}

/* TRCENA on, the counter zeroed and started; then checked: NOCYCCNT, and whether CYCCNT advances
 * over a short busy loop (it does not on an emulator that models no cycles, nor while a debugger
 * holds the DWT in reset). */
static board_dwt dwt_init(void) {
    volatile uint32_t spin;
    uint32_t before;
    CoreDebug->DEMCR |= CoreDebug_DEMCR_TRCENA_Msk;
    if ((DWT->CTRL & DWT_CTRL_NOCYCCNT_Msk) != 0U) return DWT_ABSENT;
    DWT->CYCCNT = 0U;
    DWT->CTRL |= DWT_CTRL_CYCCNTENA_Msk;
    before = DWT->CYCCNT;
    for (spin = 0U; spin < 100U; ++spin) {
    }
    return DWT->CYCCNT != before ? DWT_COUNTING : DWT_NOT_COUNTING;
}

static void systick_start(void) {
    SysTick->CTRL = 0U;
    SysTick->LOAD = (BOARD_TICK_CLOCKS - 1UL) & SysTick_LOAD_RELOAD_Msk;
    SysTick->VAL = 0U;
    SCB->SHP[SCB_SHP_SYSTICK] = 0U; /* highest configurable priority: the control loop preempts */
    SysTick->CTRL = SysTick_CTRL_CLKSOURCE_Msk | SysTick_CTRL_TICKINT_Msk | SysTick_CTRL_ENABLE_Msk;
}

void SysTick_Handler(void) {
    const uint32_t c0 = DWT->CYCCNT;
    const uint32_t v0 = SysTick->VAL;
    uint32_t c1, c2, c3, v1, v2;
    const uint32_t k = steps_done;
    float z[3], xd[3], xd_next[3], u;
    ${api}_output out;
    int reloaded;

    if (finished) return;
    desired(k, xd);
    desired(k + 1U, xd_next);
    board_read_measurement(k, z);
    /* Reading CTRL clears COUNTFLAG; read again after the step, it says whether VAL reloaded in
     * between, when v1 - v2 is not the step's time (one bit: it cannot say how often). */
    (void)SysTick->CTRL;
    c1 = DWT->CYCCNT;
    v1 = SysTick->VAL;
    if (${api}_imm_step(&controller, z, xd, xd_next, &out) == SMCIMM_OK) {
        u = out.u;
    } else {
        u = 0.0f; /* no valid output: the pump stopped, the safe state of the EHA */
        step_errors += 1U;
    }
    c2 = DWT->CYCCNT;
    v2 = SysTick->VAL;
    reloaded = (SysTick->CTRL & SysTick_CTRL_COUNTFLAG_Msk) != 0U;
    board_write_actuator(k, u);
    c3 = DWT->CYCCNT;
    if (!isfinite(u)) nonfinite_u += 1U;
    u_last = u;
    u_hash = fnv1a(u_hash, u);
    stat_add(&step_cycles, c2 - c1);
    stat_add(&isr_cycles, c3 - c0);
    if (reloaded) {
        systick_unmeasured += 1U; /* the next tick came during the step: an overrun, counted below */
    } else {
        stat_add(&step_systick, v1 - v2);
    }
    stat_add(&tick_latency, BOARD_TICK_CLOCKS - 1UL - v0);
    /* The next tick came before this one's work was done: the loop missed its deadline. */
    if ((SCB->ICSR & SCB_ICSR_PENDSTSET_Msk) != 0U) overruns += 1U;
    steps_done = k + 1U;
    if (BOARD_TICKS != 0UL && k + 1U == BOARD_TICKS) {
        SysTick->CTRL = 0U;
        finished = 1;
    }
}

/* --- The report: text built without the C library (no printf, no heap). --- */

static char line[160];
static uint32_t line_len;

static void put_text(const char *text) {
    while (*text != '\0' && line_len + 1U < sizeof line) line[line_len++] = *text++;
    line[line_len] = '\0';
}

static void put_u64(uint64_t value) {
    char digits[21];
    int n = 0;
    do {
        digits[n++] = (char)('0' + (int)(value % 10U));
        value /= 10U;
    } while (value != 0U);
    while (n > 0 && line_len + 1U < sizeof line) line[line_len++] = digits[--n];
    line[line_len] = '\0';
}

/* value / scale with `decimals` decimals (scale = 10^decimals), rounded. */
static void put_fixed(uint64_t numerator, uint64_t denominator, uint32_t decimals) {
    uint64_t scale = 1U, scaled;
    uint32_t i;
    char digits[12];
    for (i = 0U; i < decimals; ++i) scale *= 10U;
    scaled = (numerator * scale + denominator / 2U) / denominator;
    put_u64(scaled / scale);
    if (decimals == 0U) return;
    put_text(".");
    scaled %= scale;
    for (i = 0U; i < decimals; ++i) {
        digits[decimals - 1U - i] = (char)('0' + (int)(scaled % 10U));
        scaled /= 10U;
    }
    digits[decimals] = '\0';
    put_text(digits);
}

static void put_hex32(uint32_t value) {
    static const char hex[] = "0123456789abcdef";
    char digits[11];
    int i;
    digits[0] = '0';
    digits[1] = 'x';
    for (i = 0; i < 8; ++i) digits[2 + i] = hex[(value >> (28 - 4 * i)) & 0xFU];
    digits[10] = '\0';
    put_text(digits);
}

/* u with 6 decimals (|u| is bounded by u_max), and its bits, so that a reader can check it exactly. */
static void put_float(float value) {
    union {
        float f;
        uint32_t u;
    } bits;
    bits.f = value;
    if (isnan(value)) {
        put_text("nan");
    } else if (isinf(value)) {
        put_text(value < 0.0f ? "-inf" : "inf");
    } else if (fabsf(value) >= 1e9f) {
        put_text("out-of-range");
    } else {
        if (value < 0.0f) put_text("-");
        put_fixed((uint64_t)(fabsf(value) * 1e6f + 0.5f), 1000000U, 6U);
    }
    put_text(" u_last_bits=");
    put_hex32(bits.u);
}

static void flush_line(void) {
    put_text("\n");
    report_write(line);
    line_len = 0U;
    line[0] = '\0';
}

static void put_stat(const char *name, const board_stat *s) {
    put_text(name);
    if (s->n == 0U) {
        put_text(" none");
        flush_line();
        return;
    }
    put_text(" min=");
    put_u64(s->min);
    put_text(" mean=");
    put_fixed(s->sum, s->n, 1U);
    put_text(" max=");
    put_u64(s->max);
    put_text(" max_fraction_of_T=");
    put_fixed((uint64_t)s->max, BOARD_TICK_CLOCKS, 4U);
    flush_line();
}

static void report(int pll_locked, board_dwt dwt) {
    put_text("board=stm32f405 hclk_hz=");
    put_u64(BOARD_HCLK_HZ);
    put_text(" tick_hz=");
    put_u64(BOARD_TICK_HZ);
    put_text(" tick_clocks=");
    put_u64(BOARD_TICK_CLOCKS);
    put_text(pll_locked ? " pll=locked" : " pll=not-locked");
    flush_line();
    put_text("steps=");
    put_u64(steps_done);
    put_text(" overruns=");
    put_u64(overruns);
    put_text(" errors=");
    put_u64(step_errors);
    put_text(" nonfinite_u=");
    put_u64(nonfinite_u);
    put_text(" u_last=");
    put_float(u_last);
    put_text(" u_fnv1a=");
    put_hex32(u_hash);
    flush_line();
    if (dwt == DWT_COUNTING && step_cycles.n != 0U && step_cycles.max != 0U) {
        put_text("dwt=counting");
        flush_line();
        put_stat("step_cycles", &step_cycles);
        put_stat("isr_cycles", &isr_cycles);
    } else {
        put_text(dwt == DWT_ABSENT ? "dwt=absent" : "dwt=not-counting");
        put_text(" (no cycle numbers: DWT->CYCCNT ");
        put_text(dwt == DWT_ABSENT ? "is not implemented)" : "does not advance, as on an emulator)");
        flush_line();
    }
    put_stat("step_systick", &step_systick);
    put_text("step_systick_unmeasured=");
    put_u64(systick_unmeasured);
    put_text(" (steps during which SysTick reloaded: overruns)");
    flush_line();
    put_stat("tick_latency_systick", &tick_latency);
}

int main(void) {
    static const float x0[3] = {${x0_0}f, ${x0_1}f, ${x0_2}f};
    static const float P0[9] = {1e-6f, 0.0f, 0.0f, 0.0f, 1e-6f, 0.0f, 0.0f, 0.0f, 1e-6f};
    float mu0[SMCIMM_N_MODES] = {1.0f};
    ${api}_tuning tuning;
    float xd[3];
    int status;
    const int pll_locked = clock_init();
    const board_dwt dwt = dwt_init();

    report_start(pll_locked ? BOARD_HCLK_HZ : BOARD_HSI_HZ);

    ${api}_default_tuning(&tuning);
    desired(0U, xd);
    /* The initial estimate is the desired state at 0, as in example_main.c; the plant starts at x0. */
    if (${api}_imm_init(&controller, &tuning, xd, P0, mu0) != SMCIMM_OK) {
        report_write("board: ${api}_imm_init failed\n");
        report_exit(1);
    }
    board_io_init(x0);
    systick_start();
    while (!finished) __asm volatile("wfi");
    report(pll_locked, dwt);
    status = step_errors == 0U && nonfinite_u == 0U ? 0 : 1;
    put_text("end status=");
    put_u64((uint64_t)status);
    flush_line();
    report_exit(status);
}
