/* N-step closed loops over the CasADi closed-loop steps of ${step_file}.c (C99), inlined into
 * the loop; the library links this file beside ${step_file}.c, which exports CasADi's entry points. */
${private_include}
/* The rollouts' entry points, exported as CasADi exports its own. */
#if defined(_WIN32) || defined(__WIN32__) || defined(__CYGWIN__)
#define SMCIMM_EXPORT __declspec(dllexport)
#elif defined(__GNUC__) && defined(GCC_HASCLASSVISIBILITY)
#define SMCIMM_EXPORT __attribute__ ((visibility ("default")))
#else
#define SMCIMM_EXPORT
#endif

#define SMCIMM_NS_SMC ${ns_smc}
#define SMCIMM_NS_IMM ${ns_imm}
#define SMCIMM_NS_MAX ${ns_max}
#define SMCIMM_STARTED ${started}
#define SMCIMM_X ${x}
#define SMCIMM_Z_LIMIT ${z_limit}
#define SMCIMM_N_COEFFICIENTS ${n_coefficients}
#define SMCIMM_N_MODES ${r}
#define SMCIMM_N_PLANT_MODES ${r}
#define SMCIMM_STEP_SZ_ARG ${sz_arg}
#define SMCIMM_STEP_SZ_RES ${sz_res}
#define SMCIMM_STEP_SZ_IW ${sz_iw}
#define SMCIMM_STEP_SZ_W ${sz_w}

static const casadi_int smcimm_sp_tuning[3] = {${nt}, 1, 1};
static const casadi_int smcimm_sp_table[3] = {${n_table}, 1, 1};
static const char* const smcimm_rollout_names_in[7] = {"state", "tuning", "table", "xd", "W", "V", "mode"};
${names_out}
