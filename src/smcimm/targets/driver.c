/* Closed-loop driver of the embedded API, compiled unchanged for the host and for the target:
 * SMC-IMM and SMC each on a linear EHA plant (the generated mode matrices, a fault schedule
 * normal -> friction -> leakage -> normal), measurement noise from an integer generator, NaN and
 * +inf measurements. Only + - * / and comparisons outside the controller, so the host and the
 * target run the same arithmetic and every difference in u and mu comes from the controller's code
 * (its math library calls).
 *
 * Build-time settings:
 *   DRIVER_API_HEADER, DRIVER_API_PREFIX  the API's header and the prefix of its names
 *                   (smcimm_ for the double API, smcimm_f32_ for the single-precision one)
 *   DRIVER_REAL     the API's real type (double or float)
 *   DRIVER_STEPS    closed-loop steps
 *   DRIVER_TRACE    1: bracket every controller step by drv_mark_begin/drv_mark_end (instruction
 *                   counting) and print one "mark" line per step
 *   DRIVER_PAINT    1: measure each step's stack by painting (bare-metal targets only)
 * Output lines: "step k mode skipped u_imm mu_0 .. mu_(r-1) u_smc" (values as IEEE bit patterns
 * in hex), "mark i kind", "stack kind bytes", and "done" last. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "eha_matrices.h"
#include DRIVER_API_HEADER
#include "driver_common.h"

#ifndef DRIVER_STEPS
#define DRIVER_STEPS 2400
#endif
#ifndef DRIVER_TRACE
#define DRIVER_TRACE 0
#endif
#ifndef DRIVER_PAINT
#define DRIVER_PAINT 0
#endif
#if DRIVER_PAINT
#include "stack_paint.h"
#endif

enum { KIND_SMC_IMM_FIRST, KIND_SMC_IMM_VALID, KIND_SMC_IMM_HELD, KIND_SMC };
static const char *const kind_names[] = {"smc_imm_first", "smc_imm_valid", "smc_imm_held", "smc"};
static uint32_t stack_max[4];

static real F[SMCIMM_N_MODES][3][3], G[SMCIMM_N_MODES][3];
static uint32_t rng_state = 2463534242u;

__attribute__((noinline)) void drv_mark_begin(void) { __asm volatile("" ::: "memory"); }
__attribute__((noinline)) void drv_mark_end(void) { __asm volatile("" ::: "memory"); }

static real noise(void) {
    /* xorshift32; uniform on [-sqrt(3), sqrt(3)] x 1e-3: variance 1e-6, the filter's R */
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return (real)(int32_t)rng_state * (real)(1.7320508075688772e-3 / 2147483648.0);
}


static int mode_at(int k) {
    if (k < DRIVER_STEPS / 4) return 0;
    if (k < DRIVER_STEPS / 2) return 1;
    if (k < 3 * DRIVER_STEPS / 4) return 2 % SMCIMM_N_MODES;
    return 0;
}

static void plant(int mode, real x[3], real u) {
    real next[3];
    int a;
    for (a = 0; a < 3; ++a) next[a] = F[mode][a][0] * x[0] + F[mode][a][1] * x[1] + F[mode][a][2] * x[2] + G[mode][a] * u;
    for (a = 0; a < 3; ++a) x[a] = next[a];
}

static void measure(int k, const real x[3], real z[3]) {
    int a;
    for (a = 0; a < 3; ++a) z[a] = x[a] + noise();
    if (k == DRIVER_STEPS / 8 + 1 || k == 3) z[1] = (real)NAN;
    if (k == 5 * DRIVER_STEPS / 8) z[0] = (real)NAN;
    if (k == 7 * DRIVER_STEPS / 8) z[2] = (real)INFINITY;
}

static void print_bits(real v) {
    if (sizeof v == 8) {
        uint64_t b;
        memcpy(&b, &v, 8);
        printf(" %08lx%08lx", (unsigned long)(b >> 32), (unsigned long)(b & 0xFFFFFFFFu));
    } else {
        uint32_t b;
        memcpy(&b, &v, 4);
        printf(" %08lx", (unsigned long)b);
    }
}

static int finite_all(const real z[3]) {
    int a;
    for (a = 0; a < 3; ++a) if (!(z[a] - z[a] == 0)) return 0;
    return 1;
}

/* Mark, paint and call one step; the macro keeps the call in the caller's frame. */
#if DRIVER_PAINT
#define MEASURED(kind, call)                                                                   \
    do {                                                                                       \
        uintptr_t sp_ = stack_pointer();                                                       \
        uint32_t used_;                                                                        \
        stack_paint();                                                                         \
        if (DRIVER_TRACE) drv_mark_begin();                                                    \
        rc = call;                                                                             \
        if (DRIVER_TRACE) drv_mark_end();                                                      \
        used_ = stack_depth_below(sp_);                                                        \
        if (used_ > stack_max[kind]) stack_max[kind] = used_;                                  \
    } while (0)
#else
#define MEASURED(kind, call)                                                                   \
    do {                                                                                       \
        if (DRIVER_TRACE) drv_mark_begin();                                                    \
        rc = call;                                                                             \
        if (DRIVER_TRACE) drv_mark_end();                                                      \
    } while (0)
#endif

int main(void) {
    API(tuning) tuning;
    API(smc_state) smc;
    API(imm_state) imm;
    API(output) out_imm, out_smc;
    real x_imm[3], x_smc[3], xd[3], xd_next[3], z[3];
    real P0[9] = {(real)1e-6, 0, 0, 0, (real)1e-6, 0, 0, 0, (real)1e-6};
    real mu0[SMCIMM_N_MODES] = {1};
    int k, a, b, m, i, rc, kind, marks = 0;

    for (m = 0; m < SMCIMM_N_MODES; ++m)
        for (a = 0; a < 3; ++a) {
            G[m][a] = (real)EHA_G[m][a];
            for (b = 0; b < 3; ++b) F[m][a][b] = (real)EHA_F[m][a][b];
        }
    API(default_tuning)(&tuning);
    driver_desired(0, xd);
    for (a = 0; a < 3; ++a) x_imm[a] = x_smc[a] = xd[a];
    if (API(smc_init)(&smc, &tuning, xd) != SMCIMM_OK) return 1;
    if (API(imm_init)(&imm, &tuning, xd, P0, mu0) != SMCIMM_OK) return 1;
    for (k = 0; k < DRIVER_STEPS; ++k) {
        driver_desired(k, xd);
        driver_desired(k + 1, xd_next);
        measure(k, x_imm, z);
        kind = k == 0 ? KIND_SMC_IMM_FIRST : (finite_all(z) ? KIND_SMC_IMM_VALID : KIND_SMC_IMM_HELD);
        MEASURED(kind, API(imm_step)(&imm, z, xd, xd_next, &out_imm));
        if (rc != SMCIMM_OK) return 2;
        if (DRIVER_TRACE) printf("mark %d %s\n", marks++, kind_names[kind]);
        measure(k, x_smc, z);
        MEASURED(KIND_SMC, API(smc_step)(&smc, z, xd, xd_next, &out_smc));
        if (rc != SMCIMM_OK) return 2;
        if (DRIVER_TRACE) printf("mark %d %s\n", marks++, kind_names[KIND_SMC]);
        printf("step %d %d %d", k, mode_at(k), out_imm.measurement_skipped);
        print_bits(out_imm.u);
        for (i = 0; i < SMCIMM_N_MODES; ++i) print_bits(out_imm.mu[i]);
        print_bits(out_smc.u);
        printf("\n");
        plant(mode_at(k), x_imm, out_imm.u);
        plant(mode_at(k), x_smc, out_smc.u);
    }
    for (kind = 0; kind < 4; ++kind) if (DRIVER_PAINT) printf("stack %s %lu\n", kind_names[kind], (unsigned long)stack_max[kind]);
    printf("done\n");
    return 0;
}
