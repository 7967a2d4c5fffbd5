/* Instruction-count driver of the benchmark (smcimm.bench.counts), run under callgrind. */
#include <stdio.h>
#include <string.h>
#include "smcimm_embedded.h"
/* usage: count imm|held|smc 0|1 -- two warm-up steps, then one more step if the second argument is 1;
 * "held": SMC-IMM with z_0 beyond z_limit after the first step (the prediction-only step). The loop
 * body is the same instructions in every mode, so only the step differs between the counts. */
int main(int argc, char **argv) {
  smcimm_tuning t; smcimm_imm_state imm; smcimm_smc_state smc; smcimm_output out;
  double x0[3] = {0.0717, 0.0785, 0.0}, P0[9] = {1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6};
  double mu0[SMCIMM_N_MODES] = {1.0}, z[3] = {0.0716, 0.0790, 2.6}, xd[3] = {0.0718, 0.0785, -0.004};
  double xd_next[3] = {0.07181, 0.07849, -0.0041};
  int k, steps, use_imm, held;
  double *bump, increment;
  if (argc != 3) return 2;
  use_imm = strcmp(argv[1], "smc") != 0;
  held = strcmp(argv[1], "held") == 0;
  bump = held ? &z[0] : &z[2];
  increment = held ? 1e7 : 0.01;
  steps = 2 + (argv[2][0] == '1');
  smcimm_default_tuning(&t);
  if (smcimm_imm_init(&imm, &t, x0, P0, mu0) || smcimm_smc_init(&smc, &t, x0)) return 3;
  for (k = 0; k < steps; ++k) {
    if (use_imm ? smcimm_imm_step(&imm, z, xd, xd_next, &out) : smcimm_smc_step(&smc, z, xd, xd_next, &out))
      return 4;
    *bump += increment;
  }
  return 0;
}
