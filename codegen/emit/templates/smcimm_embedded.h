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
 * runtime (python -m smcimm target) measures it on Cortex-M targets.
 *
 * Contract of every *_step call that returns SMCIMM_OK or SMCIMM_ESTATE, whatever the inputs (any z,
 * xd, xd_next, NaN and inf included) and whatever the bytes of the state (a state written by its init
 * function, then corrupted in memory anywhere):
 *   - out->u is finite and |out->u| <= the u_max given to the init function (or the value that a
 *     corruption wrote over both u_max and u_max_neg, the one case of a valid state it cannot tell);
 *     out->xhat and out->mu are finite;
 *   - no access outside the state, the inputs and out (current, started: any int value);
 *   - SMC-IMM: at the start of each step a health check of the IMM state it reads, bank[current]:
 *     current and started in {0, 1}; u_max + u_max_neg == 0 (its negated copy); every mu_j >= 0 with
 *     |sum_j mu_j - 1| <= ${mu_tolerance_text}; y_hold finite; every diagonal entry of every P_j finite
 *     and >= 0. After the IMM cycle a check of its outputs: xhat finite and |u| <= u_max. A
 *     non-finite entry anywhere in x, u_prev or P on and above its diagonal reaches xhat in the next
 *     update step (the mixing weighs every mode's x and P into every mode's), and in the next step
 *     of any kind for x and u_prev; a prediction-only step reads P for no output, and no step reads
 *     P below its diagonal (P is symmetric: the kernels read P_ab for a <= b; the next cycle writes
 *     the whole of the other bank). A state that fails either check is
 *     re-initialised in the same step: bank 0 as imm_init writes it, with the init's P0 and mu0
 *     (kept in the state) and x0 = z_k where valid, else the held measurement where valid, else the
 *     init's x0_est; the step then runs as the step at k = 0 (current = 0, started = 1 after it).
 *     out->filter_reset says so (the SMCIMM_RESET_* bits of what failed; 0 on a step without reset).
 *     Not checked: symmetry and definiteness of P beyond its diagonal (a finite P with a
 *     non-negative diagonal is used as it is, and its effect decays with the covariance recursion or
 *     turns non-finite and is caught as above), and a corruption that keeps every rule (a value
 *     changed to another valid one).
 *     The packed tuning, u_max_neg and the init values are checked against the init's rules at
 *     each re-initialisation (u_max at every step): if they fail, nothing can be re-initialised, and
 *     the step gives the safe output (u = 0, xhat the held measurement or 0, mu = (1, 0, ...)), sets
 *     SMCIMM_RESET_TUNING and returns SMCIMM_ESTATE, at every step until the next imm_init. If the
 *     law of the re-initialised state still gives an invalid output (an xd, xd_next that make it
 *     unbounded), the safe output and SMCIMM_ESTATE for this step only (started = 0).
 *   - SMC: the held measurement checked finite and u_max against u_max_neg at each step; on failure
 *     the held measurement is re-set by the same rule (z_k, else the init's x0_est) and
 *     out->filter_reset = SMCIMM_RESET_ESTIMATE, or the safe output and SMCIMM_ESTATE as above.
 * Checked by a libFuzzer harness (tests/codegen/emit/fuzz/, docs/fuzzing.md). */

#ifdef __cplusplus
extern "C" {
#endif

#define SMCIMM_N_MODES ${r}
#define SMCIMM_N_TUNING ${nt}
#define SMCIMM_OK 0
#define SMCIMM_EINVAL 1 /* invalid argument (null pointer, non-finite or out-of-range setting) */
#define SMCIMM_ESTEP 2  /* the generated step reported an error */
#define SMCIMM_ESTATE 3 /* corrupted tuning or init values in the state: safe output; call the init again */
/* Bits of out->filter_reset: what the health checks found (0: no reset). */
#define SMCIMM_RESET_FLAGS 1      /* current or started not 0 or 1 */
#define SMCIMM_RESET_MU 2         /* a mode probability negative or non-finite, or their sum not 1 */
#define SMCIMM_RESET_ESTIMATE 4   /* an estimate, held measurement or u_prev non-finite */
#define SMCIMM_RESET_COVARIANCE 8 /* a covariance entry non-finite, or a diagonal entry negative */
#define SMCIMM_RESET_CYCLE 16     /* the step's outputs were invalid (xhat or mu non-finite, |u| > u_max) */
#define SMCIMM_RESET_TUNING 32    /* packed tuning, u_max copy or init values invalid: SMCIMM_ESTATE */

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
    ${real} x0[3];                                   /* the init's x0_est (for a re-initialisation) */
    ${real} u_max_neg;                               /* -u_max: checked against the tuning's at each */
                                                    /* step (one value written over both fails) */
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
    int started;                                    /* 0 before the first step (no IMM cycle then), */
                                                    /* 1 after it, 2 after SMCIMM_ESTATE */
    ${real} x0[3];                                   /* the init's x0_est, P0 and mu0, */
    ${real} P0[9];                                   /* for a re-initialisation */
    ${real} mu0[SMCIMM_N_MODES];
    ${real} u_max_neg;                               /* -u_max: checked against the tuning's at each */
                                                    /* step (one value written over both fails) */
} ${api}_imm_state;

typedef struct {
    ${real} u;                                       /* u_k [rad/s], saturated to +-u_max, never NaN */
    ${real} xhat[3];                                 /* IMM combined estimate (SMC: the held z_k) */
    ${real} mu[SMCIMM_N_MODES];                      /* mu_k used by the law (SMC: mode 0 = 1) */
    int measurement_skipped;                        /* SMC-IMM: the IMM skipped the update of z_k */
                                                    /* (non-finite or > z_limit entry; 0 at k = 0); */
                                                    /* SMC: some entry of z_k held */
    int filter_reset;                               /* SMCIMM_RESET_* bits: the state failed a health */
} ${api}_output;                                    /* check and was re-initialised (0: it passed) */

/* The default tuning: the paper's scenario (model/eha/scenarios/paper.toml, [controller] and [imm]);
 * z_limit ${default_z_limit}${z_limit_note}. */
void ${api}_default_tuning(${api}_tuning *tuning);

/* x0_est: initial estimate of the state [m, m/s, m/s^2], finite; also the held measurement until the
 * first valid one. Returns SMCIMM_OK, or SMCIMM_EINVAL (null pointer, invalid tuning). */
int ${api}_smc_init(${api}_smc_state *state, const ${api}_tuning *tuning, const ${real} x0_est[3]);
/* One standard-SMC step k (nominal model, mode 0). z: measured state at k [m, m/s, m/s^2] (NaN, inf
 * or |z_i| > z_limit: that entry is held); xd, xd_next: desired state at k and k+1 [m, m/s, m/s^2].
 * Writes out; returns SMCIMM_OK, SMCIMM_EINVAL (null pointer), SMCIMM_ESTEP or SMCIMM_ESTATE (the
 * contract above). */
int ${api}_smc_step(${api}_smc_state *state, const ${real} z[3], const ${real} xd[3],
                    const ${real} xd_next[3], ${api}_output *out);

/* x0_est as for ${api}_smc_init; P0: initial covariance of every mode filter, row-major 3x3, symmetric
 * with positive diagonal [state units^2]; mu0: initial mode probabilities (>= 0, normalised to sum 1). */
int ${api}_imm_init(${api}_imm_state *state, const ${api}_tuning *tuning, const ${real} x0_est[3],
                    const ${real} P0[9], const ${real} mu0[SMCIMM_N_MODES]);
/* One SMC-IMM step k, arguments as for ${api}_smc_step: for k >= 1 the IMM cycle with (u_(k-1), z_k),
 * then the law with mu_k. The step at k = 0 runs no IMM cycle (mu_0 = mu0). z, xd, xd_next and out
 * must not overlap each other or the state (the step reads its inputs again after writing outputs).
 * The estimates after the step are state->bank[state->current]. Returns as ${api}_smc_step. */
int ${api}_imm_step(${api}_imm_state *state, const ${real} z[3], const ${real} xd[3],
                    const ${real} xd_next[3], ${api}_output *out);

#ifdef __cplusplus
}
#endif

#endif /* ${guard} */
