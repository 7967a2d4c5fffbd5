/* Soak driver of the embedded API: SOAK_STEPS closed-loop steps of the SMC-IMM step and of the SMC
 * step, each on its own linear EHA plant (the generated mode matrices in the API's real type; the
 * plant's mode switches at random), run entirely on the target, under randomised sensor faults and
 * corruptions of the controllers' live state, drawn from a seeded PCG32 generator (reproducible: the
 * same seed draws the same faults and corruptions on every target and on the host; no draw depends on
 * a computed value).
 *
 * Per step the driver checks what the firmware contract promises: u finite and |u| <= u_max (the
 * default tuning's, not a corrupted copy), the step's return code; it counts steps whose IMM estimate
 * (out.xhat; the live bank's mu, x, P, y_hold, u_prev) is non-finite and how long that lasts; and it measures the
 * stack of every step by painting (the deepest word written below the caller's sp).
 *
 * Sensor faults (per step, each channel, as episodes): NaN, +inf, -inf, +-1e30, a denormal, stuck at
 * the value at onset, a one-step spike, a bias step, a drift. Corruptions (every few thousand steps):
 * one value of the IMM state's live or idle bank, its packed tuning, `current`, `started`, the SMC
 * state's tuning or held measurement, or one random byte of either state, overwritten with NaN, +-inf,
 * 1e30, its negation, zero, a denormal, a flipped bit or a random word.
 *
 * `current` is the index of the IMM state's live bank: a value other than 0 or 1 makes the step read
 * and write a bank outside the state. The IMM state sits between two painted guard areas: before a
 * step with `current` out of range, the driver computes the addresses the step would use (as the
 * firmware computes them); if both banks lie inside the guarded area the step runs and the driver
 * reports a write over a guard (oob_write) and an index still out of range after the step
 * (oob_index_kept), then re-initialises the state; otherwise the step would touch memory
 * the driver cannot protect, and the driver reports it (finding oob_outside_arena) and masks `current`
 * to its low bit instead of running the step with it. A firmware that checks `current` itself
 * leaves the guards intact and `current` in range: counted as oob_handled_by_firmware.
 *
 * What an application would do is done by the driver and counted: a state whose estimate stays
 * non-finite for SOAK_WATCHDOG_STEPS steps is re-initialised (watchdog_reinits); SOAK_WINDOW_STEPS
 * after a corruption, a packed tuning that still differs from the one the init function wrote is
 * restored (tuning_restores: the firmware did not notice); a plant beyond its envelope (1 m, 100 m/s,
 * 1e6 m/s^2: the end stops) is put back on the desired trajectory.
 *
 * Build-time settings (-D):
 *   DRIVER_API_HEADER, DRIVER_API_PREFIX, DRIVER_REAL   the API, as for driver.c
 *   SOAK_STEPS           closed-loop steps
 *   SOAK_SEED            seed of the generator (unsigned 32-bit)
 *   SOAK_WATCHDOG_STEPS  steps of a non-finite estimate after which the driver re-initialises the
 *                        IMM state (0: never)
 *   SOAK_PAINT           1: measure each step's stack by painting (bare-metal targets only)
 *   SOAK_FILTER_RESET    1: the API's output has a filter_reset flag (the firmware re-initialised a
 *                        corrupted filter): counted as filter_resets
 *   SOAK_PRINT_RNG       n > 0: print the generator's first n outputs and stop (reproducibility test)
 * Output lines: "count NAME N", "fault KIND EPISODES STEPS", "corrupt TARGET N", "value KIND N",
 * "violation CLASS IMM_NONFINITE IMM_OVER SMC_NONFINITE SMC_OVER", "episode CLASS N" (non-finite
 * estimate episodes begun in CLASS's window), "first NAME STEP VALUE REAL",
 * "stack NAME BYTES", and "done" last. */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "eha_matrices.h"
#include DRIVER_API_HEADER
#include "driver_common.h"

#ifndef SOAK_STEPS
#define SOAK_STEPS 20000
#endif
#ifndef SOAK_SEED
#define SOAK_SEED 1
#endif
#ifndef SOAK_PAINT
#define SOAK_PAINT 0
#endif
#ifndef SOAK_FILTER_RESET
#define SOAK_FILTER_RESET 0
#endif
#ifndef SOAK_PRINT_RNG
#define SOAK_PRINT_RNG 0
#endif
#if SOAK_PAINT
#include "stack_paint.h"
#endif

#define FAULT_ONSET_PER_STEP 0.0003 /* chance per step and channel that a sensor fault starts */
#define FAULT_MAX_STEPS 400        /* longest sensor-fault episode [steps] */
#define CORRUPT_PER_STEP 0.001     /* chance per step, outside a window, of a state corruption */
#define SOAK_WINDOW_STEPS 2000     /* a corruption's window: violations are charged to it [steps] */
#ifndef SOAK_WATCHDOG_STEPS
#define SOAK_WATCHDOG_STEPS 2000 /* non-finite estimate this long: the driver re-initialises [steps] */
#endif
#define MODE_MIN_STEPS 2000        /* shortest dwell of the plant in one mode [steps] */
#define GUARD_WORDS 512u           /* guard area on each side of the IMM state: 2 KB */
#define GUARD_PATTERN 0xA5C3A5C3u
#define PAINT_WORDS 256u           /* painted window below the caller: 1 KB, about 5 x the step's bound */
#define PAINT_GAP 32u              /* bytes left unpainted below the painting function's frame */
#define PAINT_PATTERN 0xC5A5C5A5u

/* ---- generator: PCG32 (O'Neill, XSH-RR), seeded by SOAK_SEED on stream 54 ---- */
static uint64_t pcg_state, pcg_inc;

static uint32_t pcg32(void) {
    uint64_t old = pcg_state;
    uint32_t xorshifted, rot;
    pcg_state = old * 6364136223846793005ULL + pcg_inc;
    xorshifted = (uint32_t)(((old >> 18u) ^ old) >> 27u);
    rot = (uint32_t)(old >> 59u);
    return (xorshifted >> rot) | (xorshifted << ((32u - rot) & 31u));
}

static void pcg_seed(uint64_t seed, uint64_t stream) {
    pcg_state = 0u;
    pcg_inc = (stream << 1u) | 1u;
    (void)pcg32();
    pcg_state += seed;
    (void)pcg32();
}

static real uniform(void) { return (real)(pcg32() >> 8) * (real)(1.0 / 16777216.0); } /* [0, 1) */
static uint32_t below(uint32_t n) { return pcg32() % n; }
static real symmetric(void) { return (real)2 * uniform() - (real)1; } /* [-1, 1) */

/* ---- counters ---- */
enum {
    C_IMM_RC, C_SMC_RC, C_U_IMM_NONFINITE, C_U_IMM_OVER, C_U_SMC_NONFINITE, C_U_SMC_OVER,
    C_XHAT_NONFINITE, C_BANK_NONFINITE, C_EPISODES, C_EPISODES_RECOVERED, C_EPISODES_REINIT, C_EPISODE_LONGEST,
    C_WATCHDOG, C_CURRENT_OOR, C_OOB_IN_ARENA, C_OOB_WRITE, C_OOB_KEPT, C_OOB_HANDLED, C_OOB_OUTSIDE,
    C_REINIT_AFTER_OOB, C_TUNING_IMM, C_TUNING_SMC, C_PLANT_RESETS, C_SKIPPED, C_FILTER_RESETS,
    C_PAINT_EXCEEDED, C_ESTATE_REINIT_IMM, C_ESTATE_REINIT_SMC, N_COUNTS
};
static const char *const count_names[N_COUNTS] = {
    "imm_step_errors", "smc_step_errors", "u_imm_nonfinite", "u_imm_over_u_max", "u_smc_nonfinite",
    "u_smc_over_u_max", "xhat_nonfinite_steps", "bank_nonfinite_steps", "bank_nonfinite_episodes",
    "bank_nonfinite_recovered", "bank_nonfinite_ended_by_driver_reinit", "bank_nonfinite_longest", "watchdog_reinits", "current_out_of_range_steps",
    "oob_executed_in_arena", "oob_write", "oob_index_kept", "oob_handled_by_firmware", "oob_outside_arena",
    "reinits_after_oob", "tuning_restores_imm", "tuning_restores_smc", "plant_resets",
    "measurement_skipped_steps", "filter_resets", "paint_window_exceeded", "estate_reinits_imm",
    "estate_reinits_smc"};
static unsigned long counts[N_COUNTS];
static long first_step[N_COUNTS];
static uint32_t first_value[N_COUNTS];
static real first_u[N_COUNTS];

static void count(int which, long k, uint32_t value) {
    if (counts[which]++ == 0) {
        first_step[which] = k;
        first_value[which] = value;
    }
}

enum { F_NAN, F_PINF, F_NINF, F_HUGE, F_DENORMAL, F_STUCK, F_SPIKE, F_BIAS, F_DRIFT, N_FAULTS };
static const char *const fault_names[N_FAULTS] = {"nan", "pos_inf", "neg_inf", "huge", "denormal",
                                                  "stuck", "spike", "bias", "drift"};
static unsigned long fault_episodes[N_FAULTS], fault_steps[N_FAULTS];

enum {
    T_IMM_LIVE, T_IMM_IDLE, T_IMM_TUNING, T_IMM_CURRENT, T_IMM_STARTED, T_SMC_TUNING, T_SMC_HOLD,
    T_IMM_BYTE, T_SMC_BYTE, N_TARGETS
};
static const char *const target_names[N_TARGETS] = {
    "imm_live_bank", "imm_idle_bank", "imm_tuning", "imm_current", "imm_started", "smc_tuning",
    "smc_y_hold", "imm_random_byte", "smc_random_byte"};
static unsigned long corruptions[N_TARGETS];

enum { V_NAN, V_PINF, V_NINF, V_HUGE, V_NEGATED, V_ZERO, V_DENORMAL, V_BITFLIP, V_WORD, N_VALUES };
static const char *const value_names[N_VALUES] = {"nan", "pos_inf", "neg_inf", "huge", "negated",
                                                  "zero", "denormal", "bit_flip", "random_word"};
static unsigned long value_counts[N_VALUES];
static unsigned long current_values[2]; /* [0]: the other bank (in range), [1]: out of range */

/* violations charged to the latest corruption within its window, or to none (sensor faults only) */
#define CLASS_NONE N_TARGETS
static unsigned long violations[N_TARGETS + 1][4];
static unsigned long episodes_by[N_TARGETS + 1]; /* non-finite estimate episodes, charged likewise */

/* ---- the state under test, between its guards ---- */
static struct {
    uint32_t below[GUARD_WORDS];
    API(imm_state) imm;
    uint32_t above[GUARD_WORDS];
} arena;
static API(smc_state) smc;
static real pristine_imm_tuning[SMCIMM_N_TUNING], pristine_smc_tuning[SMCIMM_N_TUNING];

static void paint_guards(void) {
    unsigned i;
    for (i = 0; i < GUARD_WORDS; ++i) arena.below[i] = arena.above[i] = GUARD_PATTERN;
}

static int guards_intact(void) {
    unsigned i;
    for (i = 0; i < GUARD_WORDS; ++i)
        if (arena.below[i] != GUARD_PATTERN || arena.above[i] != GUARD_PATTERN) return 0;
    return 1;
}

/* The banks the next IMM step reads and writes, as the firmware addresses them: the first step
 * indexes bank[current] (signed), a cycle adds (unsigned)current * sizeof(bank) to the banks' start
 * (wrapping modulo the address space). 1 if both lie within the guarded area. */
static int banks_inside_arena(int current, int started) {
    uintptr_t banks = (uintptr_t)arena.imm.bank, n = sizeof arena.imm.bank[0];
    uintptr_t lo = (uintptr_t)arena.below, hi = (uintptr_t)(arena.above + GUARD_WORDS);
    uintptr_t from, to;
    if (!started) {
        if (current < -(int)(GUARD_WORDS / 8u) || current > (int)(GUARD_WORDS / 8u)) return 0;
        from = to = (uintptr_t)(intptr_t)((intptr_t)banks + (intptr_t)current * (intptr_t)n);
    } else {
        from = banks + (uintptr_t)(unsigned)current * n;
        to = banks + (uintptr_t)(unsigned)(current ^ 1) * n;
    }
    return from >= lo && from + n <= hi && to >= lo && to + n <= hi && from + n > from && to + n > to;
}

static int finite(real v) { return v - v == 0; }

static uint32_t bits_of(real v) {
    if (sizeof v == 4) {
        uint32_t b;
        memcpy(&b, &v, 4);
        return b;
    } else {
        uint64_t b;
        memcpy(&b, &v, sizeof v);
        return (uint32_t)(b >> 32);
    }
}

static int bank_finite(const API(imm_bank) *b) {
    const real *v = b->mu;
    size_t i, n = sizeof *b / sizeof(real);
    for (i = 0; i < n; ++i) if (!finite(v[i])) return 0; /* mu, x, P, y_hold, u_prev */
    return 1;
}

/* ---- plant and trajectory ---- */
static real F[SMCIMM_N_MODES][3][3], G[SMCIMM_N_MODES][3];

static void plant(int mode, real x[3], real u) {
    real next[3];
    int a;
    for (a = 0; a < 3; ++a) next[a] = F[mode][a][0] * x[0] + F[mode][a][1] * x[1] + F[mode][a][2] * x[2] + G[mode][a] * u;
    for (a = 0; a < 3; ++a) x[a] = next[a];
}

static int plant_in_envelope(const real x[3]) {
    return finite(x[0]) && finite(x[1]) && finite(x[2]) && x[0] < (real)1 && x[0] > (real)-1
        && x[1] < (real)100 && x[1] > (real)-100 && x[2] < (real)1e6 && x[2] > (real)-1e6;
}

/* ---- sensor faults: one episode per channel at a time, applied to both loops' measurements ---- */
static const real channel_scale[3] = {(real)0.01, (real)0.1, (real)10}; /* m, m/s, m/s^2 */
static struct {
    int kind;
    long left, age;
    real magnitude;
    real stuck[2]; /* value at onset, per loop */
} fault[3];

static real noise(void) { return symmetric() * (real)1.7320508075688772e-3; } /* variance 1e-6 */

static void start_faults(const real x_imm[3], const real x_smc[3]) {
    int c;
    for (c = 0; c < 3; ++c) {
        if (fault[c].left > 0 || !(uniform() < (real)FAULT_ONSET_PER_STEP)) continue;
        fault[c].kind = (int)below(N_FAULTS);
        fault[c].left = fault[c].kind == F_SPIKE ? 1 : 1 + (long)below(FAULT_MAX_STEPS);
        fault[c].age = 0;
        fault[c].magnitude = channel_scale[c] * (real)(1 + below(100)) * (below(2) ? (real)1 : (real)-1);
        if (fault[c].kind == F_SPIKE) fault[c].magnitude *= (real)100;
        fault[c].stuck[0] = x_imm[c];
        fault[c].stuck[1] = x_smc[c];
        fault_episodes[fault[c].kind]++;
    }
}

static void measure(int loop, const real x[3], real z[3]) {
    int c;
    for (c = 0; c < 3; ++c) {
        z[c] = x[c] + noise();
        if (fault[c].left <= 0) continue;
        switch (fault[c].kind) {
        case F_NAN: z[c] = (real)NAN; break;
        case F_PINF: z[c] = (real)INFINITY; break;
        case F_NINF: z[c] = -(real)INFINITY; break;
        case F_HUGE: z[c] = fault[c].magnitude > 0 ? (real)1e30 : (real)-1e30; break;
        case F_DENORMAL: z[c] = (real)1e-40; break; /* a float denormal; a normal tiny double */
        case F_STUCK: z[c] = fault[c].stuck[loop]; break;
        case F_SPIKE: z[c] += fault[c].magnitude; break;
        case F_BIAS: z[c] += fault[c].magnitude; break;
        default: z[c] += fault[c].magnitude * (real)fault[c].age * (real)0.01; break; /* drift */
        }
    }
}

static void end_fault_step(void) {
    int c;
    for (c = 0; c < 3; ++c) {
        if (fault[c].left <= 0) continue;
        fault_steps[fault[c].kind]++;
        fault[c].left--;
        fault[c].age++;
    }
}

/* ---- corruptions ---- */
static void corrupt_real(real *p) {
    int kind = (int)below(N_VALUES);
    uint32_t bit;
    value_counts[kind]++;
    switch (kind) {
    case V_NAN: *p = (real)NAN; break;
    case V_PINF: *p = (real)INFINITY; break;
    case V_NINF: *p = -(real)INFINITY; break;
    case V_HUGE: *p = (real)1e30; break;
    case V_NEGATED: *p = -*p; break;
    case V_ZERO: *p = 0; break;
    case V_DENORMAL: *p = (real)1e-40; break;
    case V_BITFLIP:
        bit = below(8u * (uint32_t)sizeof(real));
        ((unsigned char *)p)[bit / 8u] ^= (unsigned char)(1u << (bit % 8u));
        break;
    default: {
        uint32_t w = pcg32();
        memcpy(p, &w, sizeof w); /* the low word of a double */
        break;
    }
    }
}

static int corrupt(void) {
    int target = (int)below(N_TARGETS);
    API(imm_state) *imm = &arena.imm;
    int live = imm->current & 1;
    corruptions[target]++;
    switch (target) {
    case T_IMM_LIVE:
    case T_IMM_IDLE:
        corrupt_real(&imm->bank[target == T_IMM_LIVE ? live : live ^ 1].mu[0]
                     + below((uint32_t)(sizeof imm->bank[0] / sizeof(real))));
        break;
    case T_IMM_TUNING: corrupt_real(&imm->tuning[below(SMCIMM_N_TUNING)]); break;
    case T_SMC_TUNING: corrupt_real(&smc.tuning[below(SMCIMM_N_TUNING)]); break;
    case T_SMC_HOLD: corrupt_real(&smc.y_hold[below(3)]); break;
    case T_IMM_CURRENT: {
        /* the other bank, a neighbour of the banks, or an arbitrary 32-bit value */
        static const int near[] = {2, 3, 5, -1, -2, -3};
        uint32_t pick = below(4);
        int value = pick == 0 ? imm->current ^ 1
                  : pick == 3 ? (int)pcg32()
                              : near[below((uint32_t)(sizeof near / sizeof near[0]))];
        current_values[value == 0 || value == 1 ? 0 : 1]++;
        imm->current = value;
        break;
    }
    case T_IMM_STARTED: imm->started = below(2) ? 0 : (int)(pcg32() | 1u); break;
    case T_IMM_BYTE: ((unsigned char *)imm)[below((uint32_t)sizeof *imm)] = (unsigned char)pcg32(); break;
    default: ((unsigned char *)&smc)[below((uint32_t)sizeof smc)] = (unsigned char)pcg32(); break;
    }
    return target;
}

/* ---- stack painting: a window below the caller's sp, repainted where a step wrote ---- */
#if SOAK_PAINT
static uint32_t *paint_bottom, *paint_top;
static uint32_t stack_max[3]; /* imm step, smc step, the driver's own code between steps */

__attribute__((noinline)) static void paint_window(void) {
    volatile uint32_t *p;
    paint_top = (uint32_t *)((stack_pointer() - PAINT_GAP) & ~(uintptr_t)3u);
    paint_bottom = paint_top - PAINT_WORDS;
    for (p = paint_bottom; p < (volatile uint32_t *)paint_top; ++p) *p = PAINT_PATTERN;
}

/* Bytes below sp written since the last call; repaints them. Records the window being reached. */
__attribute__((noinline)) static uint32_t written_below(uintptr_t sp, long k) {
    volatile uint32_t *p = paint_bottom;
    uint32_t depth;
    while (p < (volatile uint32_t *)paint_top && *p == PAINT_PATTERN) ++p;
    if (p == (volatile uint32_t *)paint_bottom) count(C_PAINT_EXCEEDED, k, 0u);
    depth = (uint32_t)(sp - (uintptr_t)p);
    for (; p < (volatile uint32_t *)paint_top; ++p) *p = PAINT_PATTERN;
    return depth;
}

#define MEASURED(which, call)                                                                  \
    do {                                                                                       \
        uintptr_t sp_ = stack_pointer();                                                       \
        uint32_t used_ = written_below(sp_, k);                                                \
        if (used_ > stack_max[2]) stack_max[2] = used_;                                        \
        rc = call;                                                                             \
        used_ = written_below(sp_, k);                                                         \
        if (used_ > stack_max[which]) stack_max[which] = used_;                                \
    } while (0)
#else
#define MEASURED(which, call) do { rc = call; } while (0)
#endif

static void print_summary(void) {
    int i;
    printf("param fault_onset_per_step %.9g\nparam fault_max_steps %d\nparam corrupt_per_step %.9g\n",
           FAULT_ONSET_PER_STEP, FAULT_MAX_STEPS, CORRUPT_PER_STEP);
    printf("param window_steps %d\nparam watchdog_steps %d\nparam mode_min_steps %d\n", SOAK_WINDOW_STEPS,
           SOAK_WATCHDOG_STEPS, MODE_MIN_STEPS);
    printf("param guard_bytes %u\nparam paint_window_bytes %u\n", 4u * GUARD_WORDS, 4u * PAINT_WORDS);
    for (i = 0; i < N_COUNTS; ++i) printf("count %s %lu\n", count_names[i], counts[i]);
    for (i = 0; i < N_COUNTS; ++i)
        if (counts[i] > 0 && i != C_EPISODE_LONGEST)
            printf("first %s %ld %08lx %.9g\n", count_names[i], first_step[i], (unsigned long)first_value[i],
                   (double)first_u[i]);
    for (i = 0; i < N_FAULTS; ++i) printf("fault %s %lu %lu\n", fault_names[i], fault_episodes[i], fault_steps[i]);
    for (i = 0; i < N_TARGETS; ++i) printf("corrupt %s %lu\n", target_names[i], corruptions[i]);
    for (i = 0; i < N_VALUES; ++i) printf("value %s %lu\n", value_names[i], value_counts[i]);
    printf("current in_range %lu\ncurrent out_of_range %lu\n", current_values[0], current_values[1]);
    for (i = 0; i <= N_TARGETS; ++i)
        printf("violation %s %lu %lu %lu %lu\n", i == CLASS_NONE ? "none" : target_names[i], violations[i][0],
               violations[i][1], violations[i][2], violations[i][3]);
    for (i = 0; i <= N_TARGETS; ++i)
        printf("episode %s %lu\n", i == CLASS_NONE ? "none" : target_names[i], episodes_by[i]);
#if SOAK_PAINT
    printf("stack imm_step %lu\nstack smc_step %lu\nstack between %lu\n", (unsigned long)stack_max[0],
           (unsigned long)stack_max[1], (unsigned long)stack_max[2]);
#endif
}

static void check_u(real u, real u_max, int which, long k, int charged) {
    int nonfinite = !finite(u), over = !nonfinite && !(u <= u_max && u >= -u_max);
    int which_count = nonfinite ? (which == 0 ? C_U_IMM_NONFINITE : C_U_SMC_NONFINITE)
                                : (which == 0 ? C_U_IMM_OVER : C_U_SMC_OVER);
    if (nonfinite || over) {
        if (counts[which_count] == 0) first_u[which_count] = u;
        count(which_count, k, bits_of(u));
    }
    violations[charged][2 * which] += (unsigned long)nonfinite;
    violations[charged][2 * which + 1] += (unsigned long)over;
}

int main(void) {
    API(tuning) tuning;
    API(output) out_imm, out_smc;
    real x_imm[3], x_smc[3], xd[3], xd_next[3], z[3];
    real P0[9] = {(real)1e-6, 0, 0, 0, (real)1e-6, 0, 0, 0, (real)1e-6};
    real mu0[SMCIMM_N_MODES] = {1};
    real u_max;
    long k, next_switch = 0, window_end = -1, nonfinite_run = 0;
    int a, b, m, rc, mode = 0, charged = CLASS_NONE, oob, current_before, reinit;

    pcg_seed((uint64_t)SOAK_SEED, 54u);
#if SOAK_PRINT_RNG
    for (k = 0; k < SOAK_PRINT_RNG; ++k) printf("rng %08lx\n", (unsigned long)pcg32());
    printf("done\n");
    return 0;
#endif
    for (m = 0; m < SMCIMM_N_MODES; ++m)
        for (a = 0; a < 3; ++a) {
            G[m][a] = (real)EHA_G[m][a];
            for (b = 0; b < 3; ++b) F[m][a][b] = (real)EHA_F[m][a][b];
        }
    API(default_tuning)(&tuning);
    u_max = tuning.u_max;
    driver_desired(0, xd);
    for (a = 0; a < 3; ++a) x_imm[a] = x_smc[a] = xd[a];
    paint_guards();
    if (API(smc_init)(&smc, &tuning, xd) != SMCIMM_OK) return 1;
    if (API(imm_init)(&arena.imm, &tuning, xd, P0, mu0) != SMCIMM_OK) return 1;
    memcpy(pristine_imm_tuning, arena.imm.tuning, sizeof pristine_imm_tuning);
    memcpy(pristine_smc_tuning, smc.tuning, sizeof pristine_smc_tuning);
#if SOAK_PAINT
    paint_window();
#endif
    for (k = 0; k < SOAK_STEPS; ++k) {
        driver_desired(k, xd);
        driver_desired(k + 1, xd_next);
        if (k >= next_switch) {
            mode = (int)below(SMCIMM_N_MODES);
            next_switch = k + MODE_MIN_STEPS + (long)below(10u * MODE_MIN_STEPS);
        }
        start_faults(x_imm, x_smc);
        if (k > window_end && uniform() < (real)CORRUPT_PER_STEP) {
            charged = corrupt();
            window_end = k + SOAK_WINDOW_STEPS;
        }

        /* SMC-IMM */
        current_before = arena.imm.current;
        reinit = 0;
        oob = current_before != 0 && current_before != 1;
        if (oob) {
            count(C_CURRENT_OOR, k, (uint32_t)arena.imm.current);
            if (banks_inside_arena(arena.imm.current, arena.imm.started)) {
                count(C_OOB_IN_ARENA, k, (uint32_t)arena.imm.current);
            } else {
                count(C_OOB_OUTSIDE, k, (uint32_t)arena.imm.current);
                arena.imm.current &= 1;
                oob = 0;
            }
        }
        measure(0, x_imm, z);
        MEASURED(0, API(imm_step)(&arena.imm, z, xd, xd_next, &out_imm));
        if (rc != SMCIMM_OK) {
            count(C_IMM_RC, k, (uint32_t)rc);
            out_imm.u = 0;
        }
#if defined(SMCIMM_ESTATE)
        /* The header's rule for the application: a step that returns SMCIMM_ESTATE (the state's own
         * settings are corrupted, u = 0 is the safe output) keeps doing so until the next init; the
         * driver re-initialises from its own copy of the tuning, as an application would. */
        if (rc == SMCIMM_ESTATE) {
            (void)API(imm_init)(&arena.imm, &tuning, xd, P0, mu0);
            count(C_ESTATE_REINIT_IMM, k, 0u);
            reinit = 1;
        }
#endif
        if (oob) {
            a = !guards_intact();
            b = arena.imm.current != 0 && arena.imm.current != 1;
            if (a) count(C_OOB_WRITE, k, (uint32_t)current_before);
            if (b) count(C_OOB_KEPT, k, (uint32_t)current_before);
            if (a || b) {
                paint_guards();
                (void)API(imm_init)(&arena.imm, &tuning, xd, P0, mu0);
                count(C_REINIT_AFTER_OOB, k, 0u);
                reinit = 1;
            } else {
                count(C_OOB_HANDLED, k, (uint32_t)current_before);
            }
        }
#if SOAK_FILTER_RESET
        if (out_imm.filter_reset) count(C_FILTER_RESETS, k, 0u);
#endif
        if (out_imm.measurement_skipped) counts[C_SKIPPED]++;
        check_u(out_imm.u, u_max, 0, k, charged);
        if (!finite(out_imm.xhat[0]) || !finite(out_imm.xhat[1]) || !finite(out_imm.xhat[2]))
            count(C_XHAT_NONFINITE, k, 0u);
        if (!bank_finite(&arena.imm.bank[arena.imm.current & 1])) {
            count(C_BANK_NONFINITE, k, 0u);
            if (nonfinite_run++ == 0) {
                count(C_EPISODES, k, 0u);
                episodes_by[charged]++;
            }
            if ((unsigned long)nonfinite_run > counts[C_EPISODE_LONGEST]) counts[C_EPISODE_LONGEST] = (unsigned long)nonfinite_run;
            if (SOAK_WATCHDOG_STEPS > 0 && nonfinite_run >= SOAK_WATCHDOG_STEPS) {
                (void)API(imm_init)(&arena.imm, &tuning, xd, P0, mu0);
                count(C_WATCHDOG, k, 0u);
                nonfinite_run = 0;
            }
        } else if (nonfinite_run > 0) {
            count(reinit ? C_EPISODES_REINIT : C_EPISODES_RECOVERED, k, (uint32_t)nonfinite_run);
            nonfinite_run = 0;
        }

        /* SMC */
        measure(1, x_smc, z);
        MEASURED(1, API(smc_step)(&smc, z, xd, xd_next, &out_smc));
        if (rc != SMCIMM_OK) {
            count(C_SMC_RC, k, (uint32_t)rc);
            out_smc.u = 0;
        }
#if defined(SMCIMM_ESTATE)
        if (rc == SMCIMM_ESTATE) {
            (void)API(smc_init)(&smc, &tuning, xd);
            count(C_ESTATE_REINIT_SMC, k, 0u);
        }
#endif
        check_u(out_smc.u, u_max, 1, k, charged);

        end_fault_step();
        plant(mode, x_imm, finite(out_imm.u) ? out_imm.u : 0);
        plant(mode, x_smc, finite(out_smc.u) ? out_smc.u : 0);
        a = plant_in_envelope(x_imm);
        b = plant_in_envelope(x_smc);
        if (!a || !b) {
            count(C_PLANT_RESETS, k, (uint32_t)(!a + 2 * !b)); /* 1: SMC-IMM loop, 2: SMC, 3: both */
            for (m = 0; m < 3; ++m) {
                if (!a) x_imm[m] = xd_next[m];
                if (!b) x_smc[m] = xd_next[m];
            }
        }
        if (k == window_end) {
            /* the firmware has had its window: a tuning still corrupted went unnoticed */
            if (memcmp(pristine_imm_tuning, arena.imm.tuning, sizeof pristine_imm_tuning) != 0) {
                memcpy(arena.imm.tuning, pristine_imm_tuning, sizeof pristine_imm_tuning);
                count(C_TUNING_IMM, k, 0u);
            }
            if (memcmp(pristine_smc_tuning, smc.tuning, sizeof pristine_smc_tuning) != 0) {
                memcpy(smc.tuning, pristine_smc_tuning, sizeof pristine_smc_tuning);
                count(C_TUNING_SMC, k, 0u);
            }
            charged = CLASS_NONE;
        }
    }
    printf("steps %ld seed %lu\n", (long)SOAK_STEPS, (unsigned long)SOAK_SEED);
    print_summary();
    printf("done\n");
    return 0;
}
