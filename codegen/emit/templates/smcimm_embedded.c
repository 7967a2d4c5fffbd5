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
/* Tolerance on the sum of the mode probabilities in the state (the health check, and mu0 at a
 * re-initialisation): the row tolerance, for the same reason (mu is normalised as a row is). */
#define SMCIMM_MU_TOLERANCE ${row_tolerance}
${tuning_indices}
#define SMCIMM_STARTED_FAULT 2 /* started after SMCIMM_ESTATE: every step fails the health check */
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

/* The packed tuning v (its copy in the state, checked when the filter is re-initialised) against the
 * rules of smcimm_pack, entry by entry in its layout: returns 1 if smcimm_pack could have written it. */
static int smcimm_packed_valid(const ${real} v[SMCIMM_N_TUNING]) {
    int i;
    int j;
    int n = SMCIMM_TRANSITION_INDEX;
    ${real} row;
    if (!(v[SMCIMM_EPSILON_INDEX] > 0.0${f}) || !(v[SMCIMM_U_MAX_INDEX] > 0.0${f}) || !smcimm_finite(v[SMCIMM_EPSILON_INDEX])
        || !smcimm_finite(v[SMCIMM_U_MAX_INDEX]) || !(v[SMCIMM_MU_FLOOR_INDEX] >= 0.0${f})
        || !((v[SMCIMM_MU_FLOOR_INDEX] * (${real})SMCIMM_N_MODES) < 1.0${f})
        || (!(v[SMCIMM_USE_ESTIMATE_INDEX] == 0.0${f}) && !(v[SMCIMM_USE_ESTIMATE_INDEX] == 1.0${f}))
        || !(v[SMCIMM_Z_LIMIT_INDEX] > 0.0${f}) || !(v[SMCIMM_Z_LIMIT_INDEX] <= SMCIMM_MAX_Z_LIMIT)
        || !smcimm_symmetric(&v[SMCIMM_Q_INDEX]) || !smcimm_symmetric(&v[SMCIMM_R_INDEX])${packed_extra_conditions}) {
        return 0;
    }
    for (i = 0; i < 3; ++i) {
        if (!(v[SMCIMM_V_MAX_INDEX + i] >= 0.0${f}) || !smcimm_finite(v[SMCIMM_V_MAX_INDEX + i])) return 0;
    }
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        row = 0.0${f};
        for (j = 0; j < SMCIMM_N_MODES; ++j) {
            if (!(v[n] >= 0.0${f})) return 0;
            row += v[n];
            ++n;
        }
        if (!(${fabs}(row - 1.0${f}) <= SMCIMM_ROW_TOLERANCE)) return 0;
    }
    return 1;
}

/* The fault-free value of every sum of the health checks (bit pattern +0 or -0: compares equal to 0). */
#define SMCIMM_HEALTHY 0.0${f}

/* The held measurement for a re-initialisation: z_i where it is valid (|z_i| <= z_limit, so finite), else
 * the held value y_i where that is valid, else the init's x0_i. */
static void smcimm_restart_point(const ${real} *tuning, const ${real} z[3], const ${real} y[3],
                                 const ${real} x0[3], ${real} point[3]) {
    ${real} limit = tuning[SMCIMM_Z_LIMIT_INDEX];
    int a;
    for (a = 0; a < 3; ++a) {
        if (${fabs}(z[a]) <= limit) {
            point[a] = z[a];
        } else if (${fabs}(y[a]) <= limit) {
            point[a] = y[a];
        } else {
            point[a] = x0[a];
        }
    }
}

/* The safe output, of a state fault the step cannot recover from (reason: the SMCIMM_RESET_* bits):
 * u = 0, the held measurement as the estimate (0 where not finite), mu = (1, 0, ...). */
static int smcimm_safe_output(const ${real} y[3], int reason, ${api}_output *out) {
    int i;
    out->u = 0.0${f};
    for (i = 0; i < 3; ++i) { out->xhat[i] = smcimm_finite(y[i]) ? y[i] : 0.0${f}; }
    for (i = 0; i < SMCIMM_N_MODES; ++i) { out->mu[i] = (i == 0) ? 1.0${f} : 0.0${f}; }
    out->measurement_skipped = 1;
    out->filter_reset = reason;
    return SMCIMM_ESTATE;
}

/* x0, the state's copy of the init's x0_est: finite, as the init accepts it. */
static int smcimm_point_valid(const ${real} x0[3]) {
    return smcimm_finite(x0[0]) && smcimm_finite(x0[1]) && smcimm_finite(x0[2]);
}

int ${api}_smc_init(${api}_smc_state *s, const ${api}_tuning *t, const ${real} x0_est[3]) {
    int i;
    if (!s || !x0_est || smcimm_pack(t, s->tuning) != SMCIMM_OK) return SMCIMM_EINVAL;
    for (i = 0; i < 3; ++i) {
        if (!smcimm_finite(x0_est[i])) return SMCIMM_EINVAL;
        s->y_hold[i] = x0_est[i];
        s->x0[i] = x0_est[i];
    }
    s->u_max_neg = -s->tuning[SMCIMM_U_MAX_INDEX];
    return SMCIMM_OK;
}

/* The standard-SMC step's kernel call and its outputs (out of line: the step and its recovery call it). */
SMCIMM_NOINLINE static int smcimm_smc_law(${api}_smc_state *s, const ${real} z[3], const ${real} xd[3], const ${real} xd_next[3],
                          ${api}_output *out) {
    const casadi_real *arg[SMCIMM_SMC_N_ARG];
    casadi_real *res[SMCIMM_SMC_N_RES];
    ${real} u = 0.0${f};  /* u and y are written by the kernel (cppcheck does not follow res) */
    ${real} y[3] = {0.0${f}, 0.0${f}, 0.0${f}};
    int i;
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

/* The standard-SMC step after a failed health check: the held measurement re-set by
 * smcimm_restart_point (the tuning and x0 checked first), then the step again. */
SMCIMM_NOINLINE static int smcimm_smc_recover(${api}_smc_state *s, const ${real} z[3], const ${real} xd[3],
                                              const ${real} xd_next[3], ${api}_output *out) {
    ${real} point[3];
    int status;
    if (!((s->tuning[SMCIMM_U_MAX_INDEX] + s->u_max_neg) == 0.0${f}) || !smcimm_packed_valid(s->tuning)
        || !smcimm_point_valid(s->x0)) {
        return smcimm_safe_output(s->y_hold, SMCIMM_RESET_ESTIMATE | SMCIMM_RESET_TUNING, out);
    }
    smcimm_restart_point(s->tuning, z, s->y_hold, s->x0, point);
    s->y_hold[0] = point[0]; s->y_hold[1] = point[1]; s->y_hold[2] = point[2];
    status = smcimm_smc_law(s, z, xd, xd_next, out);
    if ((status == SMCIMM_OK) && !(${fabs}(out->u) <= s->tuning[SMCIMM_U_MAX_INDEX])) {
        return smcimm_safe_output(s->y_hold, SMCIMM_RESET_ESTIMATE | SMCIMM_RESET_CYCLE, out);
    }
    out->filter_reset = SMCIMM_RESET_ESTIMATE;
    return status;
}

int ${api}_smc_step(${api}_smc_state *s, const ${real} z[3], const ${real} xd[3], const ${real} xd_next[3],
                    ${api}_output *out) {
    int status;
    if (!s || !z || !xd || !xd_next || !out) return SMCIMM_EINVAL;
    /* Health check: the held measurement finite, u_max its init value (each term 0 if so, else NaN). */
    if (!((((s->y_hold[0] * 0.0${f}) + (s->y_hold[1] * 0.0${f})) + (s->y_hold[2] * 0.0${f})) == SMCIMM_HEALTHY)
        || !((s->tuning[SMCIMM_U_MAX_INDEX] + s->u_max_neg) == 0.0${f})) {
        return smcimm_smc_recover(s, z, xd, xd_next, out);
    }
    status = smcimm_smc_law(s, z, xd, xd_next, out);
    out->filter_reset = 0;
    if ((status == SMCIMM_OK) && !(${fabs}(out->u) <= s->tuning[SMCIMM_U_MAX_INDEX])) {
        return smcimm_safe_output(s->y_hold, SMCIMM_RESET_CYCLE, out);
    }
    return status;
}

/* Write the IMM state of imm_init into bank 0 (x0, and the state's copies of P0 and mu0, which
 * smcimm_init_values_valid accepted: mu0 normalised here, as the init did). */
static void smcimm_imm_start(${api}_imm_state *s, const ${real} x0[3]) {
    int i;
    int a;
    ${real} total = 0.0${f};
    for (i = 0; i < SMCIMM_N_MODES; ++i) { total += s->mu0[i]; }
    /* Each mode's P written entry by entry: a row copy loop would become a library memmove call. */
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        s->bank[0].mu[i] = s->mu0[i] / total;
        for (a = 0; a < 3; ++a) {
            s->bank[0].x[i][a] = x0[a];
            s->bank[0].P[i][a][0] = s->P0[3 * a];
            s->bank[0].P[i][a][1] = s->P0[(3 * a) + 1];
            s->bank[0].P[i][a][2] = s->P0[(3 * a) + 2];
        }
    }
    for (a = 0; a < 3; ++a) { s->bank[0].y_hold[a] = x0[a]; }
    s->bank[0].u_prev = 0.0${f};
    s->current = 0;
    s->started = 0;
}

/* P0 and mu0 as imm_init accepts them. */
static int smcimm_init_values_valid(const ${real} P0[9], const ${real} mu0[SMCIMM_N_MODES]) {
    int i;
    ${real} total = 0.0${f};
    if (!smcimm_symmetric(P0)) return 0;
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        if (!(mu0[i] >= 0.0${f}) || !smcimm_finite(mu0[i])) return 0;
        total += mu0[i];
    }
    return total > 0.0${f};
}

int ${api}_imm_init(${api}_imm_state *s, const ${api}_tuning *t, const ${real} x0_est[3],
                    const ${real} P0[9], const ${real} mu0[SMCIMM_N_MODES]) {
    int i;
    int a;
    ${real} total = 0.0${f};
    if (!s || !x0_est || !P0 || !mu0 || smcimm_pack(t, s->tuning) != SMCIMM_OK || !smcimm_symmetric(P0)) {
        return SMCIMM_EINVAL;
    }
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        if (!(mu0[i] >= 0.0${f}) || !smcimm_finite(mu0[i])) return SMCIMM_EINVAL;
        total += mu0[i];
    }
    if (!(total > 0.0${f})) return SMCIMM_EINVAL;
    for (a = 0; a < 3; ++a) {
        if (!smcimm_finite(x0_est[a])) return SMCIMM_EINVAL;
        s->x0[a] = x0_est[a];
    }
    for (i = 0; i < 9; ++i) { s->P0[i] = P0[i]; }
    for (i = 0; i < SMCIMM_N_MODES; ++i) { s->mu0[i] = mu0[i]; }
    s->u_max_neg = -s->tuning[SMCIMM_U_MAX_INDEX];
    smcimm_imm_start(s, x0_est);
    return SMCIMM_OK;
}

/* The health check of the IMM state an SMC-IMM step reads (bank[current]), before any of it is used;
 * 1 if it passes. The rule (the header's contract): current and started in {0, 1}; u_max equal to its
 * copy; every mu_j >= 0 with |sum mu - 1| <= SMCIMM_MU_TOLERANCE (so each mu_j <= 1 + tolerance);
 * y_hold finite; every diagonal entry of every P_j finite and >= 0. The sign
 * and finiteness tests are one sum of terms that are +-0 exactly when a test passes and positive or
 * NaN otherwise (|v| - v for v >= 0, v * 0 for v finite; no term cancels another), written out by the
 * generator: one compare for the lot, no branch or loop per element. The rest of x and P, and u_prev,
 * are checked through the cycle's outputs (smcimm_output_valid): a non-finite entry of any mode's x
 * or P enters every mode's mixed x and P (weights 0 included: 0 * inf and 0 * NaN are NaN), u_prev
 * every prediction, and so xhat (a prediction-only step reads P for no output: a non-finite P is
 * caught at the next update step, having changed nothing before). */
static SMCIMM_INLINE int smcimm_imm_healthy(const ${api}_imm_state *s) {
    const ${api}_imm_bank *b;
    ${real} bad;
    ${real} total;
    if (((unsigned)s->current | (unsigned)s->started) > 1u) return 0;
    b = (const ${api}_imm_bank *)((const char *)s->bank + ((unsigned)s->current * sizeof(${api}_imm_bank)));
    ${health_terms}
    return (bad == SMCIMM_HEALTHY) && (${fabs}(total - 1.0${f}) <= SMCIMM_MU_TOLERANCE)
           && ((s->tuning[SMCIMM_U_MAX_INDEX] + s->u_max_neg) == 0.0${f});
}

/* Which tests of smcimm_imm_healthy fail (the SMCIMM_RESET_* bits), each on its own, and which x or P
 * entries are non-finite; run only after a failed check, so written for reading rather than speed. */
static int smcimm_imm_diagnose(const ${api}_imm_state *s) {
    const ${api}_imm_bank *b;
    ${real} total = 0.0${f};
    int reason = 0;
    int j;
    int a;
    int c;
    if (((unsigned)s->current > 1u) || ((unsigned)s->started > 1u)) {
        reason = SMCIMM_RESET_FLAGS;
    } else {
        if (!((s->tuning[SMCIMM_U_MAX_INDEX] + s->u_max_neg) == 0.0${f})) { reason |= SMCIMM_RESET_TUNING; }
        b = &s->bank[s->current];
        for (a = 0; a < 3; ++a) {
            if (!smcimm_finite(b->y_hold[a])) { reason |= SMCIMM_RESET_ESTIMATE; }
        }
        if (!smcimm_finite(b->u_prev)) { reason |= SMCIMM_RESET_ESTIMATE; }
        for (j = 0; j < SMCIMM_N_MODES; ++j) {
            if (!(b->mu[j] >= 0.0${f}) || !smcimm_finite(b->mu[j])) { reason |= SMCIMM_RESET_MU; }
            total += b->mu[j];
            for (a = 0; a < 3; ++a) {
                if (!smcimm_finite(b->x[j][a])) { reason |= SMCIMM_RESET_ESTIMATE; }
                if (!(b->P[j][a][a] >= 0.0${f})) { reason |= SMCIMM_RESET_COVARIANCE; }
                for (c = 0; c < 3; ++c) {
                    if (!smcimm_finite(b->P[j][a][c])) { reason |= SMCIMM_RESET_COVARIANCE; }
                }
            }
        }
        if (!(${fabs}(total - 1.0${f}) <= SMCIMM_MU_TOLERANCE)) { reason |= SMCIMM_RESET_MU; }
    }
    return reason;
}

/* Arguments of the IMM cycles: the old mu, x, P, y_hold and u_prev from bank `current` and the
 * tuning from `s`; the new mu, x, P, y_hold and u_prev into the other bank, which no argument points
 * into. The kernels write mu_k into out->mu and u_k into the new bank's u_prev as well (the two
 * arrays after their outputs). The banks are addressed by their byte offset (rather than as
 * s->bank[i]), so that the compiler forms one address per bank and reaches every element from it.
 * current is 0 or 1 here (the health check comes first). */
static void smcimm_imm_io(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3], const ${real} xd_next[3],
                          ${api}_output *out, ${real} *skipped, const casadi_real **arg, casadi_real **res) {
    char *banks = (char *)s->bank;
    const ${api}_imm_bank *from = (const ${api}_imm_bank *)(banks + ((unsigned)s->current * sizeof(${api}_imm_bank)));
    ${api}_imm_bank *to = (${api}_imm_bank *)(banks + ((unsigned)(s->current ^ 1) * sizeof(${api}_imm_bank)));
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

/* The outputs of a step (u, xhat, mu) as the contract has them: u within +-u_max, xhat and mu finite.
 * mu need not be tested: xhat = sum_j mu_j x_j is non-finite if some mu_j is (NaN * x, inf * 0 are
 * NaN, inf * x is +-inf). */
static SMCIMM_INLINE int smcimm_output_valid(const ${api}_imm_state *s, const ${api}_output *out) {
    ${real} bad = ((out->xhat[0] * 0.0${f}) + (out->xhat[1] * 0.0${f})) + (out->xhat[2] * 0.0${f});
    return (bad == SMCIMM_HEALTHY) && (${fabs}(out->u) <= s->tuning[SMCIMM_U_MAX_INDEX]);
}

/* The three kinds of SMC-IMM step are kept out of line (and out of each other), and each is the last
 * call of the API function, which the compiler can make a tail call: the stack of a step is then one
 * kernel's frame (at most the API function's and the step's besides), and no kernel takes registers
 * from another. An IMM cycle reads the state from one bank and writes it into the other, so that the
 * step can read an old value where it uses it (after writing new ones), instead of keeping every old
 * value it needs later in a register or on the stack. A re-initialisation (smcimm_imm_recover) runs
 * the law of the step at k = 0 (smcimm_imm_first_law); nothing calls back up this chain (no
 * recursion). */

/* The law of the step at k = 0: on the measurement and mu0, no IMM cycle. It updates y_hold in place:
 * the generator proved that it reads y_hold before it writes it, on the algorithm
 * (codegen.emit.casadi_c.check_in_place) and on this kernel's text (kernel_rewrite.check_reads_before_writes).
 * Returns 1 if its outputs are valid (smcimm_output_valid), 0 if not, -1 if the kernel failed. */
SMCIMM_NOINLINE static int smcimm_imm_first_law(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3],
                                                const ${real} xd_next[3], ${api}_output *out) {
    const casadi_real *arg[SMCIMM_FIRST_N_ARG];
    casadi_real *res[SMCIMM_FIRST_N_RES];
    ${api}_imm_bank *b = &s->bank[s->current];
    int i;
    arg[0] = z; arg[1] = xd; arg[2] = xd_next; arg[3] = b->mu; arg[4] = &b->x[0][0];
    arg[5] = b->y_hold; arg[6] = s->tuning;
    res[0] = &out->u; res[1] = b->y_hold; res[2] = out->xhat;
    if (smcimm_kernel_smc_imm_first(arg, res) != 0) return -1;
    for (i = 0; i < SMCIMM_N_MODES; ++i) { out->mu[i] = b->mu[i]; }
    b->u_prev = out->u;
    out->measurement_skipped = 0;
    out->filter_reset = 0;
    s->started = 1;
    return smcimm_output_valid(s, out);
}

/* The re-initialisation rule of the header. The packed tuning, u_max and the init values are checked
 * first: if any fails, the safe output and SMCIMM_ESTATE, current = 0 and started = SMCIMM_STARTED_FAULT, so that
 * every later step fails the health check and checks them again (until the next imm_init). Else bank 0
 * as imm_init writes it, at the point of smcimm_restart_point, and this step run as the step at k = 0;
 * if even that gives an invalid output (a law that the inputs xd, xd_next make unbounded), the safe
 * output and SMCIMM_ESTATE, with started = 0 (the next step starts afresh). reason: the SMCIMM_RESET_*
 * bits found so far (0 from the health check, which smcimm_imm_diagnose explains). */
SMCIMM_NOINLINE static int smcimm_imm_recover(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3],
                                              const ${real} xd_next[3], ${api}_output *out, int reason) {
    const ${real} *held = s->x0;
    ${real} point[3];
    int code = reason | smcimm_imm_diagnose(s);
    int valid;
    if ((unsigned)s->current <= 1u) { held = s->bank[s->current].y_hold; }
    if (!((s->tuning[SMCIMM_U_MAX_INDEX] + s->u_max_neg) == 0.0${f}) || !smcimm_packed_valid(s->tuning)
        || !smcimm_point_valid(s->x0) || !smcimm_init_values_valid(s->P0, s->mu0)) {
        s->current = 0;
        s->started = SMCIMM_STARTED_FAULT;
        return smcimm_safe_output(held, code | SMCIMM_RESET_TUNING, out);
    }
    if (code == 0) { code = SMCIMM_RESET_CYCLE; }  /* the health check's own tests all pass: a non-finite sum */
    smcimm_restart_point(s->tuning, z, held, s->x0, point);
    smcimm_imm_start(s, point);
    valid = smcimm_imm_first_law(s, z, xd, xd_next, out);
    if (valid < 0) return SMCIMM_ESTEP;
    if (valid == 0) {
        s->bank[0].u_prev = 0.0${f};
        s->started = 0;
        return smcimm_safe_output(s->bank[0].y_hold, code | SMCIMM_RESET_CYCLE, out);
    }
    out->filter_reset = code;
    return SMCIMM_OK;
}

/* The step at k = 0 of a state that passed the health check; an invalid output re-initialises. */
SMCIMM_NOINLINE static int smcimm_imm_first_step(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3],
                                                 const ${real} xd_next[3], ${api}_output *out) {
    int valid = smcimm_imm_first_law(s, z, xd, xd_next, out);
    if (valid < 0) return SMCIMM_ESTEP;
    if (valid == 0) return smcimm_imm_recover(s, z, xd, xd_next, out, SMCIMM_RESET_CYCLE);
    return SMCIMM_OK;
}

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
    out->filter_reset = 0;
    if (!smcimm_output_valid(s, out)) return smcimm_imm_recover(s, z, xd, xd_next, out, SMCIMM_RESET_CYCLE);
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
    out->filter_reset = 0;
    if (!smcimm_output_valid(s, out)) return smcimm_imm_recover(s, z, xd, xd_next, out, SMCIMM_RESET_CYCLE);
    return SMCIMM_OK;
}

int ${api}_imm_step(${api}_imm_state *s, const ${real} z[3], const ${real} xd[3], const ${real} xd_next[3],
                    ${api}_output *out) {
    ${real} limit;
    if (!s || !z || !xd || !xd_next || !out) return SMCIMM_EINVAL;
    if (!smcimm_imm_healthy(s)) return smcimm_imm_recover(s, z, xd, xd_next, out, 0);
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
