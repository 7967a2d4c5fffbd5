/* Example: SMC and SMC-IMM on a linear EHA plant for ${steps} steps, printing every step.
 * Build: cc -std=c99 -O2 example_main.c smcimm_embedded.c -lm
 * Output lines: k controller u x1 x2 x3 mu_0..mu_(r-1) measurement_skipped (x = plant state at k). */
#include <math.h>
#include <stdio.h>

#include "eha_matrices.h"
#include "smcimm_embedded.h"

#define STEPS ${steps}
#define FAULT_STEP ${fault_step} /* the plant switches from mode 0 (normal) to mode 1 */
#define NAN_STEP ${nan_step}   /* the velocity measurement is lost (NaN) at this step */

static void desired(int k, double xd[3]) {
    xd[0] = 0.07 + 0.01 * (k * EHA_SAMPLE_TIME); /* ramp, 0.01 m/s */
    xd[1] = 0.01;
    xd[2] = 0.0;
}

static void plant(int mode, double x[3], double u) {
    double next[3];
    int a;
    for (a = 0; a < 3; ++a)
        next[a] = EHA_F[mode][a][0] * x[0] + EHA_F[mode][a][1] * x[1] + EHA_F[mode][a][2] * x[2]
                  + EHA_G[mode][a] * u;
    for (a = 0; a < 3; ++a) x[a] = next[a];
}

static void print_step(int k, const char *name, const double x[3], const smcimm_output *out) {
    int i;
    printf("%d %s %.17g %.17g %.17g %.17g", k, name, out->u, x[0], x[1], x[2]);
    for (i = 0; i < SMCIMM_N_MODES; ++i) printf(" %.17g", out->mu[i]);
    printf(" %d\n", out->measurement_skipped);
}

int main(void) {
    smcimm_tuning tuning;
    smcimm_smc_state smc;
    smcimm_imm_state imm;
    smcimm_output out;
    double x_smc[3] = {${x0_0}, ${x0_1}, ${x0_2}};
    double x_imm[3] = {${x0_0}, ${x0_1}, ${x0_2}};
    double P0[9] = {1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 1e-6};
    double mu0[SMCIMM_N_MODES] = {1.0};
    double xd[3], xd_next[3], z[3];
    int k, a, mode;

    smcimm_default_tuning(&tuning);
    desired(0, xd);
    if (smcimm_smc_init(&smc, &tuning, xd) != SMCIMM_OK) return 1;
    if (smcimm_imm_init(&imm, &tuning, xd, P0, mu0) != SMCIMM_OK) return 1;
    for (k = 0; k < STEPS; ++k) {
        mode = k < FAULT_STEP ? 0 : 1;
        desired(k, xd);
        desired(k + 1, xd_next);
        for (a = 0; a < 3; ++a) z[a] = x_smc[a];
        if (k == NAN_STEP) z[1] = NAN;
        if (smcimm_smc_step(&smc, z, xd, xd_next, &out) != SMCIMM_OK) return 2;
        print_step(k, "smc", x_smc, &out);
        plant(mode, x_smc, out.u);
        for (a = 0; a < 3; ++a) z[a] = x_imm[a];
        if (k == NAN_STEP) z[1] = NAN;
        if (smcimm_imm_step(&imm, z, xd, xd_next, &out) != SMCIMM_OK) return 2;
        print_step(k, "smc_imm", x_imm, &out);
        plant(mode, x_imm, out.u);
    }
    return 0;
}
