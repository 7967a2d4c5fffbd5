
/* Closed-loop step k of `controller` (0 SMC, 1 SMC-IMM) on sarg (state, xd_k, xd_{k+1}, W_k, V_k, tuning,
 * plant row) into sres (next state, x_k, u_k[, mu_k, skipped_k]); 0, or nonzero for a failing step. */
static int smcimm_closed_loop_step(int controller, const casadi_real** sarg, casadi_real** sres,
                                   casadi_int* iw, casadi_real* w_step) {
  const casadi_real* cur = sarg[0];
  if (!controller) return smc_cl_step(sarg, sres, iw, w_step, 0);
  if (cur[SMCIMM_STARTED] > 0.5) {
    /* z = x + V tested here, as the step would (NaN and inf fail too, z_limit <= 1e10): a valid z
     * takes the update-only step, any other the prediction-only one. */
    const casadi_real limit = sarg[5][SMCIMM_Z_LIMIT], *x = cur + SMCIMM_X, *v = sarg[4];
    return fabs(x[0] + v[0]) <= limit && fabs(x[1] + v[1]) <= limit && fabs(x[2] + v[2]) <= limit
           ? smc_imm_cl_step_valid(sarg, sres, iw, w_step, 0)
           : smc_imm_cl_step_held(sarg, sres, iw, w_step, 0);
  }
  return smc_imm_cl_first(sarg, sres, iw, w_step, 0);
}

/* Run n closed-loop steps of `controller` (0 SMC, 1 SMC-IMM) from state0 (null: zeros); 0, or 1 for a
 * bad mode index or a failing step. Mode indices as integers (mode_int) or as doubles (mode_real, the
 * CasADi entry points'). out: per-step outputs x[3 x n], u[n], SMC-IMM mu[r x n], skipped[n], and
 * z[3 x n] = x + V, each null if not logged; the final state into state_final (if not null); the run's
 * measures into `measures` (if not null; with audit, gain, marks, scratch). One loop for every entry
 * point, so that the closed-loop step is inlined into it once (where its argument arrays are known and
 * CasADi's null tests fold). */
static SMCIMM_NOINLINE int smcimm_loop(int controller, casadi_int n, const casadi_real* state0,
                                       const casadi_real* tuning, const casadi_real* table, const casadi_real* xd,
                                       const casadi_real* W, const casadi_real* V, const casadi_real* mode_real,
                                       const long long* mode_int, casadi_real* const* out, casadi_real* state_final,
                                       casadi_int* iw, casadi_real* w, double* measures, const double* audit,
                                       const double* gain, const long long* marks, double* scratch) {
  const casadi_int n_state = controller ? SMCIMM_NS_IMM : SMCIMM_NS_SMC;
  casadi_real *cur = w, *nxt = w + SMCIMM_NS_MAX, *tmp;
  casadi_real *w_step = w + 2 * SMCIMM_NS_MAX;
  casadi_real x_block[3 * SMCIMM_BLOCK], u_block[SMCIMM_BLOCK], mu_block[SMCIMM_N_MODES * SMCIMM_BLOCK], skipped_k;
  long long mode_block[SMCIMM_BLOCK], k0, k1;
  const casadi_real* sarg[SMCIMM_STEP_SZ_ARG];
  casadi_real* sres[SMCIMM_STEP_SZ_RES];
  smcimm_measure measure;
  casadi_int i, k;
  for (i = 0; i < n_state; ++i) cur[i] = state0 ? state0[i] : 0;
  if (measures) smcimm_measure_init(audit, gain, marks, measures, scratch, &measure);
  sarg[5] = tuning;
  for (k0 = 0; k0 < n; k0 = k1) {
    casadi_real* xs = out[0] ? out[0] + 3 * k0 : x_block, *us = out[1] ? out[1] + k0 : u_block;
    casadi_real* mus = out[2] ? out[2] + SMCIMM_N_MODES * k0 : mu_block;
    k1 = n - k0 < SMCIMM_BLOCK ? n : k0 + SMCIMM_BLOCK;
    for (k = k0; k < k1; ++k) {
      long long m;
      if (mode_int) {
        m = mode_int[k];
        if (m < 0 || m >= SMCIMM_N_PLANT_MODES) return 1;
      } else {
        const casadi_real mr = mode_real[k];
        if (!(mr >= 0 && mr < SMCIMM_N_PLANT_MODES) || mr != (casadi_real)(int)mr) return 1;
        m = (int)mr;
      }
      mode_block[k - k0] = m;
      sarg[0] = cur;
      sarg[1] = xd + 3 * k;
      sarg[2] = sarg[1] + 3;
      sarg[3] = W + 3 * k;
      sarg[4] = V + 3 * k;
      sarg[6] = table + SMCIMM_N_COEFFICIENTS * m;
      sres[0] = nxt;
      sres[1] = xs + 3 * (k - k0);
      sres[2] = us + (k - k0);
      if (controller) {
        sres[3] = mus + SMCIMM_N_MODES * (k - k0);
        sres[4] = out[3] ? out[3] + k : &skipped_k;
      }
      if (smcimm_closed_loop_step(controller, sarg, sres, iw, w_step)) return 1;
      tmp = cur; cur = nxt; nxt = tmp;
    }
    if (out[4]) for (k = 3 * k0; k < 3 * k1; ++k) out[4][k] = xs[k - 3 * k0] + V[k];
    if (measures) smcimm_measure_block(&measure, n, k0, k1, xs, us, controller ? mus : 0, mode_block, xd, V);
  }
  if (measures) smcimm_measure_end(&measure, controller, n, measures);
  if (state_final) for (i = 0; i < n_state; ++i) state_final[i] = cur[i];
  return 0;
}

/* The CasADi entry points' loop. arg: state, tuning, table, xd[3 x n+1], W[3 x n], V[3 x n], mode[n];
 * res: per-step outputs (x[3 x n], u[n], SMC-IMM: mu[r x n], skipped[n]), then the final state. */
static int smcimm_rollout_loop(int controller, casadi_int n, const casadi_real** arg, casadi_real** res,
                               casadi_int* iw, casadi_real* w) {
  const casadi_int n_res = controller ? 4 : 2;
  casadi_real* out[5] = {0, 0, 0, 0, 0};
  casadi_int i;
  /* Every input but the state is needed (a null one would be all zeros: no closed loop, no tuning). */
  for (i = 1; i < 7; ++i) if (!arg[i]) return 1;
  for (i = 0; i < n_res; ++i) out[i] = res[i];
  return smcimm_loop(controller, n, arg[0], arg[1], arg[2], arg[3], arg[4], arg[5], arg[6], 0, out, res[n_res],
                     iw, w, 0, 0, 0, 0, 0);
}

/* The measured rollout (smcimm.sim.compiled.measured, through ctypes): n steps of `controller` (0 SMC,
 * 1 SMC-IMM) from state0 in one call, measured; 0, or 1 for a bad mode index or a failing step. Inputs
 * as the CasADi entry points' (mode as integers); per-step outputs x, u, mu, skipped, z = x + V (each
 * null: not logged) and the final state; audit: constants of the sliding audit, gain[n] its gain
 * terms; marks: n_switches, switch window, [near_first, near_end), then the switch steps; measures: the
 * layout of smcimm.study.metrics_in_c, all written; scratch: 2 n doubles. */
SMCIMM_EXPORT int smcimm_measured_rollout(int controller, long long n, const double* state0, const double* tuning,
                                          const double* table, const double* xd, const double* W,
                                          const double* V, const long long* mode, double* x_out, double* u_out,
                                          double* mu_out, double* skipped_out, double* z_out, double* state_final,
                                          const double* audit, const double* gain, const long long* marks,
                                          double* measures, double* scratch) {
  casadi_real w[2 * SMCIMM_NS_MAX + SMCIMM_STEP_SZ_W];
  casadi_int iw[SMCIMM_STEP_SZ_IW];
  casadi_real* out[5];
  out[0] = x_out; out[1] = u_out; out[2] = mu_out; out[3] = skipped_out; out[4] = z_out;
  return smcimm_loop(controller, n, state0, tuning, table, xd, W, V, 0, mode, out, state_final, iw, w, measures,
                     audit, gain, marks, scratch);
}
