
/* Run n closed-loop steps of `controller` (0 SMC, 1 SMC-IMM); 0, or 1 for a bad mode index or a failing
 * step. arg: state, tuning, table, xd[3 x n+1], W[3 x n], V[3 x n], mode[n]; res: per-step outputs
 * (x[3 x n], u[n], SMC-IMM: mu[r x n], skipped[n]), then the final state. */
static int smcimm_rollout_loop(int controller, casadi_int n, const casadi_real** arg, casadi_real** res,
                               casadi_int* iw, casadi_real* w) {
  static const casadi_int rows[4] = {3, 1, SMCIMM_N_MODES, 1};
  const casadi_int n_state = controller ? SMCIMM_NS_IMM : SMCIMM_NS_SMC;
  const casadi_int n_res = controller ? 4 : 2;
  casadi_real *cur = w, *nxt = w + SMCIMM_NS_MAX, *tmp;
  casadi_real *w_step = w + 2 * SMCIMM_NS_MAX;
  const casadi_real* sarg[SMCIMM_STEP_SZ_ARG];
  casadi_real* sres[SMCIMM_STEP_SZ_RES];
  casadi_int i, k;
  for (i = 0; i < n_state; ++i) cur[i] = arg[0] ? arg[0][i] : 0;
  /* Every input but the state is needed (a null one would be all zeros: no closed loop, no tuning). */
  for (i = 1; i < 7; ++i) if (!arg[i]) return 1;
  sarg[5] = arg[1];
  for (k = 0; k < n; ++k) {
    casadi_real m = arg[6][k];
    int status;
    if (!(m >= 0 && m < SMCIMM_N_PLANT_MODES) || m != (casadi_real)(int)m) return 1;
    sarg[0] = cur;
    sarg[1] = arg[3] + 3 * k;
    sarg[2] = sarg[1] + 3;
    sarg[3] = arg[4] + 3 * k;
    sarg[4] = arg[5] + 3 * k;
    sarg[6] = arg[2] + SMCIMM_N_COEFFICIENTS * (int)m;
    sres[0] = nxt;
    for (i = 0; i < n_res; ++i) sres[i + 1] = res[i] ? res[i] + rows[i] * k : 0;
    if (!controller) {
      status = smc_cl_step(sarg, sres, iw, w_step, 0);
    } else if (cur[SMCIMM_STARTED] > 0.5) {
      /* z = x + V tested here, as the step would (NaN and inf fail too, z_limit <= 1e10): a valid z
       * takes the update-only step, any other the prediction-only one. */
      const casadi_real limit = arg[1][SMCIMM_Z_LIMIT], *x = cur + SMCIMM_X, *v = sarg[4];
      status = fabs(x[0] + v[0]) <= limit && fabs(x[1] + v[1]) <= limit && fabs(x[2] + v[2]) <= limit
               ? smc_imm_cl_step_valid(sarg, sres, iw, w_step, 0)
               : smc_imm_cl_step_held(sarg, sres, iw, w_step, 0);
    } else {
      status = smc_imm_cl_first(sarg, sres, iw, w_step, 0);
    }
    if (status) return 1;
    tmp = cur; cur = nxt; nxt = tmp;
  }
  if (res[n_res]) for (i = 0; i < n_state; ++i) res[n_res][i] = cur[i];
  return 0;
}
