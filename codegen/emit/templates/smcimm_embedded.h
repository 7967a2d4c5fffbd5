#ifndef ${guard}
#define ${guard}
/* Embedded API of the SMC (2.3)-(2.10) and SMC-IMM (3.1)-(3.10), (4.1)-(4.2) controller steps of
 * Gadsden et al., "A Sliding Mode Controller Based on the Interacting Multiple Model Strategy".
 * ${precision_note}
 * C99, no heap allocation, no global state (all state lives in the caller's structs), only <math.h>
 * (and the freestanding <stdint.h>).
 * Sample time T = ${T} s; the model matrices of the ${r} modes (${modes}) are compiled in.
 *
 * Firmware files: ${files};
 * nothing else (smcimm_step.c, smcimm_rollout.c and eha_matrices.h serve the simulation and the
 * example). Link with -lm. smcimm.mk and smcimm.cmake beside this file list the files and the
 * warning flags they are checked with.
 *
 * Units: the state is [position m, velocity m/s, acceleration m/s^2], the input u the pump speed
 * [rad/s]. Timing: call one *_step per sample period T. At step k: sample z_k, call the step with
 * z_k, xd_k and xd_(k+1), then apply out->u for the period from k to k+1 (zero-order hold). One step
 * costs a bounded number of operations (no loops that depend on data); the targets command of the
 * runtime (python -m smcimm target) measures it on Cortex-M targets. */

#ifdef __cplusplus
extern "C" {
#endif

#define SMCIMM_N_MODES ${r}
#define SMCIMM_N_TUNING ${nt}
#define SMCIMM_OK 0
#define SMCIMM_EINVAL 1 /* invalid argument (null pointer, non-finite or out-of-range setting) */
#define SMCIMM_ESTEP 2  /* the generated step reported an error */

typedef struct {
    ${real} epsilon;                                 /* boundary-layer constant of (2.9)-(2.10), > 0, in */
                                                    /* the units of s = C e (m/s^2 for C = [c1 c2 1]) */
    ${real} u_max;                                   /* input saturation [rad/s], > 0 */
    ${real} v_max[3];                                /* measurement-noise bound of (2.10), >= 0 [m, m/s, m/s^2] */
    ${real} mu_floor;                                /* lower bound of every mode probability, [0, 1/r) */
    int use_estimate;                               /* SMC-IMM acts on the IMM estimate (3.9) if 1, */
                                                    /* on the measurement if 0 */
    ${real} z_limit;                                 /* |z_i| > z_limit is treated as non-finite, */
                                                    /* (0, ${max_z_limit}]; default ${default_z_limit} */
    ${real} transition[SMCIMM_N_MODES][SMCIMM_N_MODES]; /* [i][j] = P(mode j at k+1 | mode i at k), rows sum to 1 */
    ${real} Q[3][3];                                 /* IMM process-noise covariance (symmetric) [state units^2] */
    ${real} R[3][3];                                 /* IMM measurement-noise covariance (symmetric) [state units^2] */
} ${api}_tuning;
${limits_note}
typedef struct {
    ${real} tuning[SMCIMM_N_TUNING];                 /* packed by the init function */
    ${real} y_hold[3];                               /* last valid value of each measurement */
} ${api}_smc_state;

/* The IMM state of one step (the state holds two: see ${api}_imm_state). */
typedef struct {
    ${real} mu[SMCIMM_N_MODES];                      /* mode probabilities */
    ${real} x[SMCIMM_N_MODES][3];                    /* mode-matched estimates [m, m/s, m/s^2] */
    ${real} P[SMCIMM_N_MODES][3][3];                 /* mode-matched covariances (symmetric) [state units^2] */
    ${real} y_hold[3];                               /* last valid value of each measurement */
    ${real} u_prev;                                  /* u_(k-1), input of the next IMM cycle [rad/s] */
} ${api}_imm_bank;

typedef struct {
    ${real} tuning[SMCIMM_N_TUNING];
    ${api}_imm_bank bank[2];                         /* bank[current]: the IMM state after the last step; */
                                                    /* an IMM cycle reads it and writes the other bank */
    int current;                                    /* 0 or 1 */
    int started;                                    /* 0 before the first step (no IMM cycle then) */
} ${api}_imm_state;

typedef struct {
    ${real} u;                                       /* u_k [rad/s], saturated to +-u_max, never NaN */
    ${real} xhat[3];                                 /* IMM combined estimate (SMC: the held z_k) */
    ${real} mu[SMCIMM_N_MODES];                      /* mu_k used by the law (SMC: mode 0 = 1) */
    int measurement_skipped;                        /* SMC-IMM: the IMM skipped the update of z_k */
} ${api}_output;                                    /* (non-finite or > z_limit entry; 0 at k = 0); */
                                                    /* SMC: some entry of z_k held */

/* The default tuning: the paper's scenario (model/eha/scenarios/paper.toml, [controller] and [imm]);
 * z_limit ${default_z_limit}${z_limit_note}. */
void ${api}_default_tuning(${api}_tuning *tuning);

/* x0_est: initial estimate of the state [m, m/s, m/s^2], finite; also the held measurement until the
 * first valid one. Returns SMCIMM_OK, or SMCIMM_EINVAL (null pointer, invalid tuning). */
int ${api}_smc_init(${api}_smc_state *state, const ${api}_tuning *tuning, const ${real} x0_est[3]);
/* One standard-SMC step k (nominal model, mode 0). z: measured state at k [m, m/s, m/s^2] (NaN, inf
 * or |z_i| > z_limit: that entry is held); xd, xd_next: desired state at k and k+1 [m, m/s, m/s^2].
 * Writes out; returns SMCIMM_OK, SMCIMM_EINVAL (null pointer) or SMCIMM_ESTEP. */
int ${api}_smc_step(${api}_smc_state *state, const ${real} z[3], const ${real} xd[3],
                    const ${real} xd_next[3], ${api}_output *out);

/* x0_est as for ${api}_smc_init; P0: initial covariance of every mode filter, row-major 3x3, symmetric
 * with positive diagonal [state units^2]; mu0: initial mode probabilities (>= 0, normalised to sum 1). */
int ${api}_imm_init(${api}_imm_state *state, const ${api}_tuning *tuning, const ${real} x0_est[3],
                    const ${real} P0[9], const ${real} mu0[SMCIMM_N_MODES]);
/* One SMC-IMM step k, arguments as for ${api}_smc_step: for k >= 1 the IMM cycle with (u_(k-1), z_k),
 * then the law with mu_k. The step at k = 0 runs no IMM cycle (mu_0 = mu0). z, xd, xd_next and out
 * must not overlap each other or the state (the step reads its inputs again after writing outputs).
 * The estimates after the step are state->bank[state->current]. */
int ${api}_imm_step(${api}_imm_state *state, const ${real} z[3], const ${real} xd[3],
                    const ${real} xd_next[3], ${api}_output *out);

#ifdef __cplusplus
}
#endif

#endif /* ${guard} */
