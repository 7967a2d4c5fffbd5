
/* ${name}: ${n} closed-loop steps. */
static const casadi_int ${name}_sp_state[3] = {${ns}, 1, 1};
static const casadi_int ${name}_sp_xd[3] = {3, ${n1}, 1};
static const casadi_int ${name}_sp_3n[3] = {3, ${n}, 1};
static const casadi_int ${name}_sp_1n[3] = {1, ${n}, 1};
${sp_rn}
SMCIMM_EXPORT int ${name}(const casadi_real** arg, casadi_real** res, casadi_int* iw,
                         casadi_real* w, int mem) {
  (void)mem;
  return smcimm_rollout_loop(${ctrl}, ${n}, arg, res, iw, w);
}
SMCIMM_EXPORT int ${name}_checkout(void) { return 0; }
SMCIMM_EXPORT void ${name}_release(int mem) { (void)mem; }
SMCIMM_EXPORT void ${name}_incref(void) {}
SMCIMM_EXPORT void ${name}_decref(void) {}
SMCIMM_EXPORT casadi_int ${name}_n_in(void) { return 7; }
SMCIMM_EXPORT casadi_int ${name}_n_out(void) { return ${n_out}; }
SMCIMM_EXPORT casadi_real ${name}_default_in(casadi_int i) { (void)i; return 0; }
SMCIMM_EXPORT const char* ${name}_name_in(casadi_int i) {
  return i >= 0 && i < 7 ? smcimm_rollout_names_in[i] : 0;
}
SMCIMM_EXPORT const char* ${name}_name_out(casadi_int i) {
  return i >= 0 && i < ${n_out} ? smcimm_rollout_names_out_${controller}[i] : 0;
}
SMCIMM_EXPORT const casadi_int* ${name}_sparsity_in(casadi_int i) {
  switch (i) {
    case 0: return ${name}_sp_state;
    case 1: return smcimm_sp_tuning;
    case 2: return smcimm_sp_table;
    case 3: return ${name}_sp_xd;
    case 4: case 5: return ${name}_sp_3n;
    case 6: return ${name}_sp_1n;
    default: return 0;
  }
}
SMCIMM_EXPORT const casadi_int* ${name}_sparsity_out(casadi_int i) {
  switch (i) {
${out_cases}
    default: return 0;
  }
}
SMCIMM_EXPORT int ${name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw,
                              casadi_int* sz_w) {
  if (sz_arg) *sz_arg = 7;
  if (sz_res) *sz_res = ${n_out};
  if (sz_iw) *sz_iw = SMCIMM_STEP_SZ_IW;
  if (sz_w) *sz_w = 2 * SMCIMM_NS_MAX + SMCIMM_STEP_SZ_W;
  return 0;
}
