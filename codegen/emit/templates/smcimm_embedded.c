#include "${header}"

#include <math.h>
#include <stdint.h>

/* ${precision_note}
 * The kernels further down are CasADi's C of the four controller steps, reduced by the generator to
 * static functions of (arg, res) (codegen.emit.firmware_kernels); everything in this file but the API declared in
 * ${header} is static, so the file links beside any other (e.g. smcimm_step.c, or the other
 * precision's API). */
#define casadi_real ${real}
#define casadi_inf INFINITY

#define SMCIMM_Z_LIMIT_INDEX ${z_limit_index} /* position of z_limit in the packed tuning vector */
/* Largest accepted z_limit. ${max_z_limit_reason} */
#define SMCIMM_MAX_Z_LIMIT ${max_z_limit}
/* Largest finite value: a test |v| <= SMCIMM_REAL_MAX is false for NaN and +-inf. */
#define SMCIMM_REAL_MAX ${real_max}
/* Tolerance on the sum of a transition row. ${row_tolerance_reason} */
#define SMCIMM_ROW_TOLERANCE ${row_tolerance}
${extra_defines}
#define SMCIMM_SMC_N_ARG ${smc_n_arg}
#define SMCIMM_SMC_N_RES ${smc_n_res}
#define SMCIMM_FIRST_N_ARG ${first_n_arg}
#define SMCIMM_FIRST_N_RES ${first_n_res}
#define SMCIMM_CYCLE_N_ARG ${cycle_n_arg}
#define SMCIMM_CYCLE_N_RES ${cycle_n_res}
#if defined(__GNUC__)
#define SMCIMM_NOINLINE __attribute__((noinline))
#define SMCIMM_INLINE inline __attribute__((always_inline))
#else
#define SMCIMM_NOINLINE
#define SMCIMM_INLINE inline
#endif

${fast_exp}
${kernels}
/* The default tuning: model/eha/scenarios/paper.toml ([controller] and [imm]), in the field order of
 * ${api}_tuning. */
void ${api}_default_tuning(${api}_tuning *t) {
    if (!t) return;
    ${default_tuning}
}

static int smcimm_finite(${real} v) { return ${fabs}(v) <= SMCIMM_REAL_MAX; }

/* M: row-major 3x3; finite, exactly symmetric, positive diagonal. */
static int smcimm_symmetric(const ${real} *M) {
    int i;
    int j;
    for (i = 0; i < 3; ++i) {
        if (!(M[4 * i] > 0.0${f})) return 0;
        for (j = 0; j < 3; ++j) if ((M[(3 * i) + j] != M[(3 * j) + i]) || !smcimm_finite(M[(3 * i) + j])) return 0;
    }
    return 1;
}
${extra_checks}
/* Validate and pack the tuning in the layout of the generated steps' tuning vector. */
static int smcimm_pack(const ${api}_tuning *t, ${real} v[SMCIMM_N_TUNING]) {
    int i;
    int j;
    int n = 0;
    ${real} row;
    if (!t || !(t->epsilon > 0.0${f}) || !(t->u_max > 0.0${f}) || !smcimm_finite(t->epsilon)
        || !smcimm_finite(t->u_max) || !(t->mu_floor >= 0.0${f}) || !((t->mu_floor * SMCIMM_N_MODES) < 1.0${f})
        || !smcimm_symmetric(&t->Q[0][0]) || !smcimm_symmetric(&t->R[0][0])${extra_conditions}
        || !(t->z_limit > 0.0${f}) || !(t->z_limit <= SMCIMM_MAX_Z_LIMIT)) {
        return SMCIMM_EINVAL;
    }
    v[n++] = t->epsilon;
    v[n++] = t->u_max;
    for (i = 0; i < 3; ++i) {
        if (!(t->v_max[i] >= 0.0${f}) || !smcimm_finite(t->v_max[i])) return SMCIMM_EINVAL;
        v[n++] = t->v_max[i];
    }
    v[n++] = t->mu_floor;
    v[n++] = t->use_estimate ? 1.0${f} : 0.0${f};
    v[n++] = t->z_limit;
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        row = 0.0${f};
        for (j = 0; j < SMCIMM_N_MODES; ++j) {
            if (!(t->transition[i][j] >= 0.0${f})) return SMCIMM_EINVAL;
            row += t->transition[i][j];
            v[n++] = t->transition[i][j];
        }
        if (!(${fabs}(row - 1.0${f}) <= SMCIMM_ROW_TOLERANCE)) return SMCIMM_EINVAL;
    }
    for (i = 0; i < 3; ++i) for (j = 0; j < 3; ++j) v[n++] = t->Q[i][j];
    for (i = 0; i < 3; ++i) for (j = 0; j < 3; ++j) v[n++] = t->R[i][j];
    return SMCIMM_OK;
}

int ${api}_smc_init(${api}_smc_state *s, const ${api}_tuning *t, const ${real} x0_est[3]) {
    int i;
    if (!s || !x0_est || smcimm_pack(t, s->tuning) != SMCIMM_OK) return SMCIMM_EINVAL;
    for (i = 0; i < 3; ++i) {
        if (!smcimm_finite(x0_est[i])) return SMCIMM_EINVAL;
        s->y_hold[i] = x0_est[i];
    }
    return SMCIMM_OK;
}

int ${api}_smc_step(${api}_smc_state *s, const ${real} z[3], const ${real} xd[3], const ${real} xd_next[3],
                    ${api}_output *out) {
    const casadi_real *arg[SMCIMM_SMC_N_ARG];
    casadi_real *res[SMCIMM_SMC_N_RES];
    ${real} u;
    ${real} y[3];
    int i;
    if (!s || !z || !xd || !xd_next || !out) return SMCIMM_EINVAL;
    arg[0] = z; arg[1] = xd; arg[2] = xd_next; arg[3] = s->y_hold; arg[4] = s->tuning;
    res[0] = &u; res[1] = y;
    if (smcimm_kernel_smc_step(arg, res) != 0) return SMCIMM_ESTEP;
    out->u = u;
    out->measurement_skipped = 0;
    for (i = 0; i < 3; ++i) {
        if (!(${fabs}(z[i]) <= s->tuning[SMCIMM_Z_LIMIT_INDEX])) { out->measurement_skipped = 1; }  /* NaN too */
        s->y_hold[i] = out->xhat[i] = y[i];
    }
    for (i = 0; i < SMCIMM_N_MODES; ++i) { out->mu[i] = (i == 0) ? 1.0${f} : 0.0${f}; }
    return SMCIMM_OK;
}

int ${api}_imm_init(${api}_imm_state *s, const ${api}_tuning *t, const ${real} x0_est[3],
                    const ${real} P0[9], const ${real} mu0[SMCIMM_N_MODES]) {
    int i;
    int a;
    int b;
    ${real} total = 0.0${f};
    if (!s || !x0_est || !P0 || !mu0 || smcimm_pack(t, s->tuning) != SMCIMM_OK || !smcimm_symmetric(P0)) {
        return SMCIMM_EINVAL;
    }
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        if (!(mu0[i] >= 0.0${f}) || !smcimm_finite(mu0[i])) return SMCIMM_EINVAL;
        total += mu0[i];
    }
    if (!(total > 0.0${f})) return SMCIMM_EINVAL;
    for (a = 0; a < 3; ++a) if (!smcimm_finite(x0_est[a])) return SMCIMM_EINVAL;
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        s->bank[0].mu[i] = mu0[i] / total;
        for (a = 0; a < 3; ++a) {
            s->bank[0].x[i][a] = x0_est[a];
            for (b = 0; b < 3; ++b) { s->bank[0].P[i][a][b] = P0[(3 * a) + b]; }
        }
    }
    for (a = 0; a < 3; ++a) { s->bank[0].y_hold[a] = x0_est[a]; }
    s->bank[0].u_prev = 0.0${f};
    s->current = 0;
    s->started = 0;
    return SMCIMM_OK;
}

/* Arguments of the IMM cycles: the old mu, x, P, y_hold and u_prev from bank `current` and the
 * tuning from `s`; the new mu, x, P, y_hold and u_prev into the other bank, which no argument points
 * into. The kernels write mu_k into out->mu and u_k into the new bank's u_prev as well (the two
 * arrays after their outputs). The banks are addressed by their byte offset (rather than as
 * s->bank[i]), so that the compiler forms one address per bank and reaches every element from it. */
static void smcimm_imm_io(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3], const ${real} xd_next[3],
                          ${api}_output *out, ${real} *skipped, const casadi_real **arg, casadi_real **res) {
    char *banks = (char *)s->bank;
    const ${api}_imm_bank *from = (const ${api}_imm_bank *)(banks + (unsigned)s->current * sizeof(${api}_imm_bank));
    ${api}_imm_bank *to = (${api}_imm_bank *)(banks + (unsigned)(s->current ^ 1) * sizeof(${api}_imm_bank));
    int i;
    arg[0] = z; arg[1] = xd; arg[2] = xd_next; arg[3] = from->mu; arg[4] = &from->x[0][0];
    arg[5] = &from->P[0][0][0]; arg[6] = &from->u_prev; arg[7] = from->y_hold; arg[8] = s->tuning;
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        res[2 * i] = to->x[i];
        res[(2 * i) + 1] = &to->P[i][0][0];
    }
    res[2 * SMCIMM_N_MODES] = to->mu; res[(2 * SMCIMM_N_MODES) + 1] = out->xhat;
    res[(2 * SMCIMM_N_MODES) + 2] = &out->u; res[(2 * SMCIMM_N_MODES) + 3] = to->y_hold;
    res[(2 * SMCIMM_N_MODES) + 4] = skipped;
    res[SMCIMM_CYCLE_N_RES] = out->mu; res[SMCIMM_CYCLE_N_RES + 1] = &to->u_prev;
}

/* The three kinds of SMC-IMM step are kept out of line (and out of each other), and each is the last
 * call of the API function, which the compiler can make a tail call: the stack of a step is then one
 * kernel's frame (at most the API function's besides), and no kernel takes registers from another.
 * An IMM cycle reads the state from one bank and writes it into the other, so that the step can read
 * an old value where it uses it (after writing new ones), instead of keeping every old value it
 * needs later in a register or on the stack. */

/* IMM cycle with a valid measurement: the update step. */
SMCIMM_NOINLINE static int smcimm_imm_valid_step(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3],
                                                 const ${real} xd_next[3], ${api}_output *out) {
    const casadi_real *arg[SMCIMM_CYCLE_N_ARG];
    casadi_real *res[SMCIMM_CYCLE_N_RES + 2];
    ${real} skipped;
    smcimm_imm_io(s, z, xd, xd_next, out, &skipped, arg, res);
    if (smcimm_kernel_smc_imm_step_valid(arg, res) != 0) return SMCIMM_ESTEP;
    s->current ^= 1;
    out->measurement_skipped = 0;
    return SMCIMM_OK;
}

/* IMM cycle with a held measurement (some z_i non-finite or beyond z_limit): the prediction-only step. */
SMCIMM_NOINLINE static int smcimm_imm_held_step(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3],
                                                const ${real} xd_next[3], ${api}_output *out) {
    const casadi_real *arg[SMCIMM_CYCLE_N_ARG];
    casadi_real *res[SMCIMM_CYCLE_N_RES + 2];
    ${real} skipped;
    smcimm_imm_io(s, z, xd, xd_next, out, &skipped, arg, res);
    if (smcimm_kernel_smc_imm_step_held(arg, res) != 0) return SMCIMM_ESTEP;
    s->current ^= 1;
    out->measurement_skipped = 1;
    return SMCIMM_OK;
}

/* The step at k = 0: the law on the measurement and mu0, no IMM cycle. It updates y_hold in place:
 * the generator proved that it reads y_hold before it writes it, on the algorithm
 * (codegen.emit.casadi_c.check_in_place) and on this kernel's text (kernel_rewrite.check_reads_before_writes). */
SMCIMM_NOINLINE static int smcimm_imm_first_step(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3],
                                                 const ${real} xd_next[3], ${api}_output *out) {
    const casadi_real *arg[SMCIMM_FIRST_N_ARG];
    casadi_real *res[SMCIMM_FIRST_N_RES];
    ${api}_imm_bank *b = &s->bank[s->current];
    int i;
    arg[0] = z; arg[1] = xd; arg[2] = xd_next; arg[3] = b->mu; arg[4] = &b->x[0][0];
    arg[5] = b->y_hold; arg[6] = s->tuning;
    res[0] = &out->u; res[1] = b->y_hold; res[2] = out->xhat;
    if (smcimm_kernel_smc_imm_first(arg, res) != 0) return SMCIMM_ESTEP;
    for (i = 0; i < SMCIMM_N_MODES; ++i) { out->mu[i] = b->mu[i]; }
    b->u_prev = out->u;
    out->measurement_skipped = 0;
    s->started = 1;
    return SMCIMM_OK;
}

int ${api}_imm_step(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3], const ${real} xd_next[3],
                    ${api}_output *out) {
    ${real} limit;
    if (!s || !z || !xd || !xd_next || !out) return SMCIMM_EINVAL;
    if (!s->started) return smcimm_imm_first_step(s, z, xd, xd_next, out);
    limit = s->tuning[SMCIMM_Z_LIMIT_INDEX];
    /* The measurement test of the IMM cycle is made here: a valid z takes the update step, which has
     * no masking of the prediction-only branch, and the held step is taken otherwise; both give
     * exactly the numbers of the generated smc_imm_step (tested). NaN fails the test, and so does inf
     * (z_limit <= SMCIMM_MAX_Z_LIMIT, checked by the init function). */
    if ((${fabs}(z[0]) <= limit) && (${fabs}(z[1]) <= limit) && (${fabs}(z[2]) <= limit)) {  /* unrolled */
        return smcimm_imm_valid_step(s, z, xd, xd_next, out);
    }
    return smcimm_imm_held_step(s, z, xd, xd_next, out);
}
