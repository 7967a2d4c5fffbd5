#ifndef SMCIMM_EMBEDDED_H
#define SMCIMM_EMBEDDED_H
/* Embedded API of the SMC (2.3)-(2.10) and SMC-IMM (3.1)-(3.10), (4.1)-(4.2) controller steps.
 * C99, plain doubles, no heap allocation, no global state; all state lives in the caller's structs.
 * Sample time ${T} s; the model matrices of the ${r} modes (${modes}) are compiled in. */

#define SMCIMM_N_MODES ${r}
#define SMCIMM_N_TUNING ${nt}
#define SMCIMM_OK 0
#define SMCIMM_EINVAL 1 /* invalid argument (null pointer, non-finite or out-of-range setting) */
#define SMCIMM_ESTEP 2  /* the generated step reported an error */

typedef struct {
    double epsilon;                                 /* boundary-layer constant of (2.9)-(2.10), > 0 */
    double u_max;                                   /* input saturation [rad/s], > 0 */
    double v_max[3];                                /* measurement-noise bound of (2.10), >= 0 */
    double mu_floor;                                /* lower bound of every mode probability */
    int use_estimate;                               /* SMC-IMM acts on the IMM estimate (3.9) if 1 */
    double z_limit;                                 /* |z_i| > z_limit is treated as non-finite, */
                                                    /* (0, 1e10]; default 1e6 */
    double transition[SMCIMM_N_MODES][SMCIMM_N_MODES]; /* [i][j] = P(mode j at k+1 | mode i at k) */
    double Q[3][3];                                 /* IMM process-noise covariance (symmetric) */
    double R[3][3];                                 /* IMM measurement-noise covariance (symmetric) */
} smcimm_tuning;

typedef struct {
    double tuning[SMCIMM_N_TUNING];                 /* packed by the init function */
    double y_hold[3];                               /* last finite value of each measurement */
} smcimm_smc_state;

typedef struct {
    double tuning[SMCIMM_N_TUNING];
    double mu[SMCIMM_N_MODES];                      /* mode probabilities */
    double x[SMCIMM_N_MODES][3];                    /* mode-matched estimates */
    double P[SMCIMM_N_MODES][3][3];                 /* mode-matched covariances (symmetric) */
    double u_prev;                                  /* u_(k-1), input of the next IMM cycle */
    double y_hold[3];
    int started;                                    /* 0 before the first step (no IMM cycle then) */
} smcimm_imm_state;

typedef struct {
    double u;                                       /* u_k [rad/s], saturated, never NaN */
    double xhat[3];                                 /* IMM combined estimate (SMC: the held z_k) */
    double mu[SMCIMM_N_MODES];                      /* mu_k used by the law (SMC: mode 0 = 1) */
    int measurement_skipped;                        /* SMC-IMM: the IMM skipped the update of z_k */
} smcimm_output;                                   /* (non-finite or > z_limit entry; 0 at k = 0); */
                                                    /* SMC: some entry of z_k held */

/* Defaults: epsilon 0.01, u_max 1000, v_max 3e-3, mu_floor 1e-6, Pi 0.999 diagonal,
 * Q = R = 1e-6 I, act on the measurement, z_limit 1e6. */
void smcimm_default_tuning(smcimm_tuning *tuning);

int smcimm_smc_init(smcimm_smc_state *state, const smcimm_tuning *tuning, const double x0_est[3]);
/* One standard-SMC step (nominal model). z: measurement (NaN/inf entries are held). */
int smcimm_smc_step(smcimm_smc_state *state, const double z[3], const double xd[3],
                    const double xd_next[3], smcimm_output *out);

/* P0: initial covariance of every mode filter, row-major 3x3; mu0 is normalised to sum 1. */
int smcimm_imm_init(smcimm_imm_state *state, const smcimm_tuning *tuning, const double x0_est[3],
                    const double P0[9], const double mu0[SMCIMM_N_MODES]);
/* One SMC-IMM step k: for k >= 1 the IMM cycle with (u_(k-1), z_k), then the law with mu_k. */
int smcimm_imm_step(smcimm_imm_state *state, const double z[3], const double xd[3],
                    const double xd_next[3], smcimm_output *out);

#endif /* SMCIMM_EMBEDDED_H */
