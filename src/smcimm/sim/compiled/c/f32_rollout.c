/* Closed loop of the single-precision embedded API (smcimm_embedded_f32.c, the file a Cortex-M4F
 * runs) around the double-precision plant, for the simulation's single-precision backend.
 *
 * Per step k: z_k = x_k + V_k in double, rounded to float for the controller (a value beyond the
 * float range becomes inf and is held like any non-finite entry); the controller step runs in float
 * exactly as on the MCU; its u_k is widened to double (exact) and the plant (5.1)-(5.3) advances in
 * double: x_(k+1) = A x_k + b u_k + c(x_k) e_3 + W_k, with one row of the plant coefficient table
 * (model.COEFFICIENT_NAMES) and the generated step of smcimm_plant.h (emitted from the CasADi graph the
 * double rollouts inline, model.coefficient_step). The plant is the physics being simulated, not the
 * firmware: it keeps double precision.
 *
 * The tuning arrives as the double tuning vector of the manifest's layout (epsilon, u_max,
 * v_max[3], mu_floor, use_estimate, z_limit, transition[r*r], Q[9], R[9]) and is rounded to float
 * once, at init. All state lives in the caller's buffer (smcimm_f32_loop_size bytes): consecutive
 * runs continue one closed loop. */
#include <stddef.h>

#include "smcimm_embedded_f32.h"
#include "smcimm_plant.h"

typedef struct {
    int controller;                 /* 0 SMC, 1 SMC-IMM */
    double x[3];                    /* plant state x_k [m, m/s, m/s^2] */
    smcimm_f32_smc_state smc;
    smcimm_f32_imm_state imm;
} smcimm_f32_loop;

size_t smcimm_f32_loop_size(void);
int smcimm_f32_loop_init(void *buffer, int controller, const double *tuning, const double *x0,
                         const double *x0_est, const double *P0, const double *mu0);
int smcimm_f32_loop_run(void *buffer, long n, const double *table, int n_plant, const double *xd,
                        const double *W, const double *V, const int *mode, double *x_out, double *u_out,
                        double *mu_out, unsigned char *skipped_out, double *x_final);

size_t smcimm_f32_loop_size(void) { return sizeof(smcimm_f32_loop); }

static void smcimm_f32_unpack(const double *v, smcimm_f32_tuning *t) {
    int i, j, n = 0;
    t->epsilon = (float)v[n++];
    t->u_max = (float)v[n++];
    for (i = 0; i < 3; ++i) t->v_max[i] = (float)v[n++];
    t->mu_floor = (float)v[n++];
    t->use_estimate = v[n++] > 0.5;
    t->z_limit = (float)v[n++];
    for (i = 0; i < SMCIMM_N_MODES; ++i)
        for (j = 0; j < SMCIMM_N_MODES; ++j) t->transition[i][j] = (float)v[n++];
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) t->Q[i][j] = (float)v[n++];
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) t->R[i][j] = (float)v[n++];
}

/* 0, or the init function's status (SMCIMM_EINVAL: invalid tuning or initial state). */
int smcimm_f32_loop_init(void *buffer, int controller, const double *tuning, const double *x0,
                         const double *x0_est, const double *P0, const double *mu0) {
    smcimm_f32_loop *loop = (smcimm_f32_loop *)buffer;
    smcimm_f32_tuning t;
    float est[3], P[9], mu[SMCIMM_N_MODES];
    int i;
    smcimm_f32_unpack(tuning, &t);
    loop->controller = controller;
    for (i = 0; i < 3; ++i) {
        loop->x[i] = x0[i];
        est[i] = (float)x0_est[i];
    }
    if (!controller) return smcimm_f32_smc_init(&loop->smc, &t, est);
    for (i = 0; i < 9; ++i) P[i] = (float)P0[i];
    for (i = 0; i < SMCIMM_N_MODES; ++i) mu[i] = (float)mu0[i];
    return smcimm_f32_imm_init(&loop->imm, &t, est, P, mu);
}

/* n steps; xd (n+1) x 3, W, V, x_out n x 3 row-major, mode n entries in [0, n_plant), mu_out n x r
 * (SMC-IMM), x_final 3. Returns 0, -1 for a mode index out of range, else the step's status; on an
 * error the loop stops (the buffer holds the state before the failing step). */
int smcimm_f32_loop_run(void *buffer, long n, const double *table, int n_plant, const double *xd,
                        const double *W, const double *V, const int *mode, double *x_out, double *u_out,
                        double *mu_out, unsigned char *skipped_out, double *x_final) {
    smcimm_f32_loop *loop = (smcimm_f32_loop *)buffer;
    double *x = loop->x;
    long k;
    int i;
    for (k = 0; k < n; ++k) {
        const double *c, *v = V + 3 * k, *w = W + 3 * k;
        const double *plant_arg[3];
        double *plant_res[1];
        float z[3], d[3], d_next[3];
        smcimm_f32_output out;
        double u, x_next[3];
        int status;
        if (mode[k] < 0 || mode[k] >= n_plant) return -1;
        c = table + SMCIMM_PLANT_N_COEFFICIENTS * mode[k];
        for (i = 0; i < 3; ++i) {
            z[i] = (float)(x[i] + v[i]);
            d[i] = (float)xd[3 * k + i];
            d_next[i] = (float)xd[3 * k + 3 + i];
        }
        status = loop->controller ? smcimm_f32_imm_step(&loop->imm, z, d, d_next, &out)
                                  : smcimm_f32_smc_step(&loop->smc, z, d, d_next, &out);
        if (status) return status;
        u = (double)out.u;
        for (i = 0; i < 3; ++i) x_out[3 * k + i] = x[i];
        u_out[k] = u;
        if (loop->controller) {
            for (i = 0; i < SMCIMM_N_MODES; ++i) mu_out[SMCIMM_N_MODES * k + i] = (double)out.mu[i];
            skipped_out[k] = (unsigned char)(out.measurement_skipped != 0);
        }
        plant_arg[0] = x;
        plant_arg[1] = &u;
        plant_arg[2] = c;
        plant_res[0] = x_next;
        smcimm_plant_step(plant_arg, plant_res);
        for (i = 0; i < 3; ++i) x[i] = x_next[i] + w[i];
    }
    if (x_final)
        for (i = 0; i < 3; ++i) x_final[i] = x[i];
    return 0;
}
