/* libFuzzer harness of the firmware API (generated/smcimm_embedded*.c): the contract in the header,
 * under hostile inputs, tunings and corrupted state. Built once per precision by
 * tests/codegen/emit/fuzz_run.py (clang -fsanitize=fuzzer,address,undefined; -DSMCIMM_FUZZ_SINGLE
 * selects the float API); docs/fuzzing.md says what it checks and what it found.
 *
 * The fuzz bytes are read as a program: a header (controller, the tuning's edits, x0, P0, mu0), then
 * steps, each with its inputs (a trajectory of small values, any entry of which the bytes may replace
 * by NaN, +-inf, the largest finite value, a denormal, raw bits, ...) and optionally a corruption of
 * the state before the step (a field of the bank in use or the other, current, started, the packed
 * tuning, the init values, or any byte range of the struct). The state and out are allocated on the
 * heap at their exact size, so that ASan sees any access outside them. Every violation of the
 * contract is a __builtin_trap (libFuzzer saves the input):
 *   - the step returns SMCIMM_OK or SMCIMM_ESTATE (init: SMCIMM_OK or SMCIMM_EINVAL);
 *   - u finite, |u| <= the init's u_max (or the value a corruption wrote over both u_max and
 *     u_max_neg); xhat and mu finite; SMCIMM_ESTATE gives u = 0 and a reason;
 *   - after the step current in {0, 1} and started in {0, 1, 2};
 *   - a state that breaks a rule of the health check before a step (the harness's own reading of
 *     the header's rule, on an unchanged tuning) gives out.filter_reset != 0 in that step: the
 *     rule's tests, a non-finite x (any step), u_prev (any step after the first), P above its
 *     diagonal (an update step);
 *   - no reset (and SMCIMM_OK) while nothing was corrupted and every input was a small value. */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#ifdef SMCIMM_FUZZ_TRACE
#include <stdio.h>
#endif

#ifdef SMCIMM_FUZZ_SINGLE
#include "smcimm_embedded_f32.h"
typedef float real;
#define API(name) smcimm_f32_##name
#define REAL_BIG 3.40282347e+38f
#define REAL_TINY 1.40129846e-45f
#define MU_TOLERANCE 1e-6f
#define REAL_HUGE 1e38f
#else
#include "smcimm_embedded.h"
typedef double real;
#define API(name) smcimm_##name
#define REAL_BIG 1.7976931348623157e308
#define REAL_TINY 4.9406564584124654e-324
#define MU_TOLERANCE 1e-9
#define REAL_HUGE 1e300
#endif

#define N SMCIMM_N_MODES
#define CHECK(condition) do { if (!(condition)) __builtin_trap(); } while (0)
#define MAX_STEPS 48
/* Position of u_max and z_limit in the packed tuning (epsilon, u_max, v_max[3], mu_floor,
 * use_estimate, z_limit, ...); checked against the tuning at each init. */
#define U_MAX_INDEX 1
#define Z_LIMIT_INDEX 7

typedef struct {
    const uint8_t *data;
    size_t size;
    size_t at;
} reader;

static unsigned byte(reader *r) { return (r->at < r->size) ? r->data[r->at++] : 0u; }

static int is_finite(real v) { return fabs((double)v) <= (double)REAL_BIG; }

/* A real from the bytes: one byte picks the kind; `sane` is set to 0 unless it is a small value. */
static real value(reader *r, real typical, int *sane) {
    unsigned kind = byte(r);
    real v;
    switch (kind % 16u) {
    case 0: *sane = 0; return (real)NAN;
    case 1: *sane = 0; return (real)INFINITY;
    case 2: *sane = 0; return -(real)INFINITY;
    case 3: *sane = 0; return REAL_BIG;
    case 4: *sane = 0; return -REAL_BIG;
    case 5: *sane = 0; return REAL_TINY;
    case 6: *sane = 0; return -REAL_HUGE;
    case 7: *sane = 0; return -(real)0.0;
    case 8: {
        unsigned char bytes[sizeof(real)];
        size_t i;
        for (i = 0; i < sizeof(real); ++i) bytes[i] = (unsigned char)byte(r);
        memcpy(&v, bytes, sizeof v);
        *sane = 0;
        return v;
    }
    case 9: *sane = 0; return typical * (real)((int)byte(r) - 128) * (real)1e3;  /* a big step */
    case 10: *sane = 0; return (real)ldexp(1.0, (int)byte(r) - 128);
    default: return typical + (real)((int)byte(r) - 128) * (real)1e-4;  /* small */
    }
}

/* The harness's own reading of the header's health-check rule: 1 if the step must report a reset. */
static int must_reset(const API(imm_state) *s, const real z[3]) {
    const API(imm_bank) *b;
    real total;
    int j, a, c, valid;
    if ((unsigned)s->current > 1u || (unsigned)s->started > 1u) return 1;
    if (!(s->tuning[U_MAX_INDEX] + s->u_max_neg == (real)0)) return 1;
    b = &s->bank[s->current];
    total = b->mu[0];
    for (j = 1; j < N; ++j) total += b->mu[j];
    if (!(fabs((double)(total - (real)1)) <= (double)MU_TOLERANCE)) return 1;
    for (a = 0; a < 3; ++a) if (!is_finite(b->y_hold[a])) return 1;
    valid = 1;
    for (a = 0; a < 3; ++a) valid &= fabs((double)z[a]) <= (double)s->tuning[Z_LIMIT_INDEX];
    for (j = 0; j < N; ++j) {
        if (!(b->mu[j] >= (real)0) || !is_finite(b->mu[j])) return 1;
        for (a = 0; a < 3; ++a) {
            if (!is_finite(b->x[j][a])) return 1;
            if (!(b->P[j][a][a] >= (real)0) || !is_finite(b->P[j][a][a])) return 1;
            /* the upper triangle: the kernels read no P_ab with a > b */
            for (c = a + 1; c < 3; ++c) if (s->started && valid && !is_finite(b->P[j][a][c])) return 1;
        }
    }
    if (s->started && !is_finite(b->u_prev)) return 1;
    return 0;
}

/* Write one corrupted value or byte range into the state (or its tuning); returns 1 if it wrote. */
static int corrupt(reader *r, unsigned char *bytes, size_t size, API(imm_state) *imm, API(smc_state) *smc) {
    unsigned what = byte(r);
    int sane = 1;
    int bank = (int)(byte(r) & 1u);
    unsigned i = byte(r);
    if (!imm) {
        switch (what % 4u) {
        case 0: smc->y_hold[i % 3u] = value(r, 0, &sane); return 1;
        case 1: smc->tuning[i % SMCIMM_N_TUNING] = value(r, 1, &sane); return 1;
        case 2: smc->u_max_neg = value(r, -1000, &sane); return 1;
        default: break;
        }
    } else {
        API(imm_bank) *b = &imm->bank[((unsigned)imm->current <= 1u) ? (imm->current ^ bank) : bank];
        switch (what % 12u) {
        case 0: b->mu[i % N] = value(r, (real)0.5, &sane); return 1;
        case 1: b->x[i % N][(i / N) % 3u] = value(r, 0, &sane); return 1;
        case 2: (&b->P[0][0][0])[i % (9u * N)] = value(r, (real)1e-6, &sane); return 1;
        case 3: b->y_hold[i % 3u] = value(r, 0, &sane); return 1;
        case 4: b->u_prev = value(r, 0, &sane); return 1;
        case 5: {  /* any int */
            unsigned v = byte(r) | (byte(r) << 8) | (byte(r) << 16) | (byte(r) << 24);
            if (i & 1u) { imm->current = (int)v; } else { imm->started = (int)v; }
            return 1;
        }
        case 6: imm->tuning[i % SMCIMM_N_TUNING] = value(r, 1, &sane); return 1;
        case 7: imm->u_max_neg = value(r, -1000, &sane); return 1;
        case 8: imm->x0[i % 3u] = value(r, 0, &sane); return 1;
        case 9: imm->P0[i % 9u] = value(r, (real)1e-6, &sane); return 1;
        case 10: imm->mu0[i % N] = value(r, 1, &sane); return 1;
        default: break;  /* a flipped bit anywhere, or the non-symmetric P of one off-diagonal */
        }
    }
    {
        size_t at = ((size_t)byte(r) | ((size_t)byte(r) << 8)) % size;
        size_t n = 1u + byte(r) % 8u;
        size_t k;
        for (k = 0; k < n && at + k < size; ++k) bytes[at + k] ^= (unsigned char)byte(r);
    }
    return 1;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    reader r = {data, size, 0};
    unsigned head = byte(&r);
    int use_imm = (int)(head & 1u);
    int sane_inputs = 1;
    int sane = 1;
    int corrupted = 0;
    int status, k, i, n_steps, edits;
    API(tuning) t;
    real x0[3] = {0, 0, 0};
    real P0[9] = {(real)1e-6, 0, 0, 0, (real)1e-6, 0, 0, 0, (real)1e-6};
    real mu0[N];
    real u_max, bound, tuning_at_init[SMCIMM_N_TUNING];
    real z[3], xd[3], xd_next[3];
    API(imm_state) *imm = NULL;
    API(smc_state) *smc = NULL;
    API(output) *out = (API(output) *)malloc(sizeof *out);
    for (i = 0; i < N; ++i) mu0[i] = (i == 0) ? (real)1 : (real)0;
    API(default_tuning)(&t);
    /* Hostile settings for the init to refuse (or accept): edits of the tuning, x0, P0, mu0. */
    edits = (int)((head >> 1) % 4u);
    for (k = 0; k < edits; ++k) {
        unsigned field = byte(&r);
        real v = value(&r, 1, &sane);
        switch (field % 10u) {
        case 0: t.epsilon = v; break;
        case 1: t.u_max = v; break;
        case 2: t.v_max[field / 10u % 3u] = v; break;
        case 3: t.mu_floor = v; break;
        case 4: t.z_limit = v; break;
        case 5: t.transition[field / 10u % N][field / 40u % N] = v; break;
        case 6: (&t.Q[0][0])[field / 10u % 9u] = v; break;
        case 7: (&t.R[0][0])[field / 10u % 9u] = v; break;
        case 8: x0[field / 10u % 3u] = v; break;
        default: if (field & 0x80u) { P0[field / 10u % 9u] = v; } else { mu0[field / 10u % N] = v; } break;
        }
    }
    t.use_estimate = (int)((head >> 3) & 1u);
    if (use_imm) {
        imm = (API(imm_state) *)malloc(sizeof *imm);
        status = API(imm_init)(imm, &t, x0, P0, mu0);
    } else {
        smc = (API(smc_state) *)malloc(sizeof *smc);
        status = API(smc_init)(smc, &t, x0);
    }
    CHECK(status == SMCIMM_OK || status == SMCIMM_EINVAL);
    if (status != SMCIMM_OK) goto done;
    CHECK(t.u_max > 0 && is_finite(t.u_max));
    u_max = t.u_max;
    memcpy(tuning_at_init, imm ? imm->tuning : smc->tuning, sizeof tuning_at_init);
    CHECK(tuning_at_init[U_MAX_INDEX] == t.u_max && tuning_at_init[Z_LIMIT_INDEX] == t.z_limit);
    if (edits > 0) sane_inputs = 0;  /* another accepted tuning: resets are allowed */
    n_steps = (int)(byte(&r) % MAX_STEPS);
    for (k = 0; k < n_steps && r.at < r.size; ++k) {
        unsigned op = byte(&r);
        int expect = 0;
        real phase = (real)k * (real)1e-2;
        for (i = 0; i < 3; ++i) {
            xd[i] = (real)1e-2 * (real)sin((double)phase + i);
            xd_next[i] = (real)1e-2 * (real)sin((double)phase + 1e-2 + i);
            z[i] = xd[i];
        }
        if (op & 1u) z[byte(&r) % 3u] = value(&r, z[0], &sane_inputs);
        if (op & 2u) xd[byte(&r) % 3u] = value(&r, xd[0], &sane_inputs);
        if (op & 4u) xd_next[byte(&r) % 3u] = value(&r, xd_next[0], &sane_inputs);
        if (op & 8u) z[byte(&r) % 3u] = value(&r, z[1], &sane_inputs);
        if ((op & 0x30u) == 0x30u) {
            corrupted |= corrupt(&r, imm ? (unsigned char *)imm : (unsigned char *)smc,
                                 imm ? sizeof *imm : sizeof *smc, imm, smc);
        }
        memset(out, 0xA5, sizeof *out);
        bound = u_max;  /* unless a corruption wrote one valid value over both u_max and its copy */
        {
            const real *packed = imm ? imm->tuning : smc->tuning;
            real negated = imm ? imm->u_max_neg : smc->u_max_neg;
            if (packed[U_MAX_INDEX] + negated == (real)0 && packed[U_MAX_INDEX] > u_max) bound = packed[U_MAX_INDEX];
        }
        if (imm) {
            int tuning_kept = memcmp(tuning_at_init, imm->tuning, sizeof tuning_at_init) == 0;
            expect = tuning_kept && must_reset(imm, z);
#ifdef SMCIMM_FUZZ_TRACE
            fprintf(stderr, "before step %d: current %d started %d\n", k, imm->current, imm->started);
#endif
            status = API(imm_step)(imm, z, xd, xd_next, out);
#ifdef SMCIMM_FUZZ_TRACE
            fprintf(stderr, "after step %d: current %d started %d\n", k, imm->current, imm->started);
#endif
            CHECK((unsigned)imm->current <= 1u && (unsigned)imm->started <= 2u);
        } else {
            expect = !is_finite(smc->y_hold[0]) || !is_finite(smc->y_hold[1]) || !is_finite(smc->y_hold[2]);
            status = API(smc_step)(smc, z, xd, xd_next, out);
        }
#ifdef SMCIMM_FUZZ_TRACE  /* a replay's log (fuzz_run.py --trace FILE) */
        fprintf(stderr, "step %d op %02x z %g %g %g xd %g %g %g xd_next %g %g %g: status %d u %g xhat %g %g %g "
                "reset %d expect %d corrupted %d sane %d\n", k, op, (double)z[0], (double)z[1], (double)z[2],
                (double)xd[0], (double)xd[1], (double)xd[2], (double)xd_next[0], (double)xd_next[1],
                (double)xd_next[2], status, (double)out->u, (double)out->xhat[0], (double)out->xhat[1],
                (double)out->xhat[2], out->filter_reset, expect, corrupted, sane_inputs);
#endif
        CHECK(status == SMCIMM_OK || status == SMCIMM_ESTATE);
        CHECK(is_finite(out->u) && fabs((double)out->u) <= (double)bound);
        for (i = 0; i < 3; ++i) CHECK(is_finite(out->xhat[i]));
        for (i = 0; i < N; ++i) CHECK(is_finite(out->mu[i]));
        CHECK(out->measurement_skipped == 0 || out->measurement_skipped == 1);
        CHECK(out->filter_reset >= 0 && out->filter_reset < 64);
        if (status == SMCIMM_ESTATE) CHECK(out->u == 0 && out->filter_reset != 0);
        if (expect) CHECK(out->filter_reset != 0);
        if (!corrupted && sane_inputs) CHECK(status == SMCIMM_OK && out->filter_reset == 0);
    }
done:
    free(imm);
    free(smc);
    free(out);
    return 0;
}
