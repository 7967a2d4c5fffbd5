"""C sources of the controller: CasADi's CodeGenerator output and the generated rollout loop.

``smcimm_step.c/.h`` hold CasADi's entry points (steps and closed-loop steps, see :func:`step_functions`).
``smcimm_rollout.c`` holds the N-step closed loops as C loops over those steps, exposed with CasADi's
external-function API (``casadi.external`` loads them). It includes a private copy of ``smcimm_step.c``
(entry points ``static``, internal symbols renamed), so the compiler inlines the closed-loop step into
the loop, where its argument arrays are known and CasADi's per-element null tests fold away (measured
about 5 % fewer instructions per closed-loop step); the shared library is both files, ``smcimm_step.c``
exporting CasADi's entry points. One rollout entry point per controller and chunk length
(:data:`ROLLOUT_CHUNKS`); a horizon is run as a sequence of chunks, each continuing from the final state
of the previous one. A loop rather than ``mapaccum``: the mapaccum graph copies the constant inputs and
stores the accumulator history (47 doubles per step), which measured 4x slower than a plain C loop.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import casadi as ca

from codegen import closed_loop as cl
from codegen import controller as ctl

__all__ = ["STEP_FILE", "ROLLOUT_FILE", "ROLLOUT_CHUNKS", "CODEGEN_OPTIONS", "in_place_pairs", "step_functions",
           "check_in_place", "casadi_sources", "private_step_include", "rollout_source", "rollout_name"]

STEP_FILE = "smcimm_step"
ROLLOUT_FILE = "smcimm_rollout"
#: Chunk lengths of the compiled rollouts (a horizon is split into its decimal digits).
ROLLOUT_CHUNKS = (10000, 1000, 100, 10, 1)
#: CasADi CodeGenerator options. No option makes CasADi's file pass ``-Wextra -Werror``: the entry
#: points keep unused ``iw``, ``w`` and ``mem`` parameters (see codegen.embedded for how the
#: embedded translation unit includes it warning-free).
CODEGEN_OPTIONS = {"with_header": True, "with_export": True, "casadi_real": "double"}


def in_place_pairs(n_modes: int) -> dict[str, tuple[tuple[str, str], ...]]:
    """Output -> input pairs that the embedded API passes as the same array, per Function name.

    The embedded step updates its state in place (no copy). That is valid only because every read of
    the input comes before every write of the output in the emitted code; :func:`check_in_place`
    proves it from the algorithm before anything is written. The held step (rare, and without the
    update) reads a copy of the state instead: its prediction-only outputs are written early.
    """
    by_mode = (*((f"{v}{j}_next", f"{v}s") for j in range(n_modes) for v in ("x", "P")), ("mu_next", "mu"),
               ("y_hold_next", "y_hold"))
    return {"smc_imm_step_valid": by_mode,
            "smc_imm_first": (("y_hold_next", "y_hold"),),
            "smc_step": (("y_hold_next", "y_hold"),)}


def step_functions(model: ctl.ControllerConstants) -> list[ca.Function]:
    """The Functions emitted into ``smcimm_step.c``, in file order."""
    return [
        ctl.smc_step_function(model),
        ctl.smc_imm_first_function(model),
        ctl.smc_imm_step_function(model),
        ctl.smc_imm_step_by_mode_function(model, "valid"),
        ctl.smc_imm_step_by_mode_function(model, "held"),
        cl.plant_step_function(),
        cl.closed_loop_step_function(model, "smc"),
        cl.closed_loop_first_function(model),
        cl.closed_loop_step_function(model, "smc_imm", measurement="valid"),
        cl.closed_loop_step_function(model, "smc_imm", measurement="held"),
    ]


def check_in_place(function: ca.Function, pairs: tuple[tuple[str, str], ...]) -> None:
    """Raise ``RuntimeError`` unless, for each ``(output, input)`` pair, the last read of the input comes
    before the first write of the output in ``function``'s SX algorithm (the order of the emitted C).

    Then calling the generated C with the output and the input on the same array is exact.
    """
    reads: dict[int, int] = {}
    writes: dict[int, int] = {}
    for k in range(function.n_instructions()):
        op = function.instruction_id(k)
        if op == ca.OP_INPUT:
            reads[function.instruction_input(k)[0]] = k
        elif op == ca.OP_OUTPUT:
            writes.setdefault(function.instruction_output(k)[0], k)
    for output, input_ in pairs:
        i, o = function.index_in(input_), function.index_out(output)
        if o in writes and reads.get(i, -1) > writes[o]:
            raise RuntimeError(f"{function.name()}: {output} is written before the last read of {input_} "
                               f"(instructions {writes[o]} < {reads[i]}); it cannot share its array")


def casadi_sources(model: ctl.ControllerConstants) -> dict[str, str]:
    """CodeGenerator output (``smcimm_step.c`` and ``.h``) as text; deterministic, path-free.

    Checks :func:`in_place_pairs` on every Function it emits (``RuntimeError`` if an aliasing would be
    wrong).
    """
    generator = ca.CodeGenerator(f"{STEP_FILE}.c", CODEGEN_OPTIONS)
    pairs = in_place_pairs(model.n_modes)
    for function in step_functions(model):
        check_in_place(function, pairs.get(function.name(), ()))
        generator.add(function)
    with tempfile.TemporaryDirectory() as tmp:
        generator.generate(str(Path(tmp)) + "/")
        texts = {name: (Path(tmp) / name).read_text(encoding="utf-8")
                 for name in (f"{STEP_FILE}.c", f"{STEP_FILE}.h")}
    for name, text in texts.items():
        if tmp in text:
            raise RuntimeError(f"CasADi wrote the temporary path into {name}")
    return texts


def private_step_include(prefix: str) -> str:
    """C text that includes ``smcimm_step.c`` as a private copy in the including translation unit.

    Entry points ``static`` (``CASADI_SYMBOL_EXPORT``), so the compiler may inline a step where its
    argument arrays are known and CasADi's per-element null tests fold away; internal symbols renamed
    to ``prefix`` (``CODEGEN_PREFIX``), so the file links beside a separately compiled ``smcimm_step.c``.
    Used by the embedded API, the rollout loops and the benchmark's plain C loop.
    """
    return "\n".join([
        f"/* A private copy of {STEP_FILE}.c: static entry points (inlined where they are called) and",
        f" * internal symbols renamed (this file links beside a separately compiled {STEP_FILE}.c). Its",
        " * unused iw/w/mem parameters and entry points are why the include is wrapped. The header after",
        " * the file: a declaration without a storage class after a static definition keeps internal",
        " * linkage (C99 6.2.2). */",
        "#if defined(__GNUC__)", "#pragma GCC diagnostic push",
        '#pragma GCC diagnostic ignored "-Wunused-parameter"', '#pragma GCC diagnostic ignored "-Wunused-function"',
        "#endif", "#define CASADI_SYMBOL_EXPORT static", "#define CASADI_CODEGEN_PREFIX",
        f"#define CODEGEN_PREFIX {prefix}", f'#include "{STEP_FILE}.c"', f'#include "{STEP_FILE}.h"',
        "#if defined(__GNUC__)", "#pragma GCC diagnostic pop", "#endif", ""])


def rollout_name(controller: str, n_steps: int) -> str:
    """Entry point of the compiled rollout of ``n_steps`` steps."""
    return f"{controller}_rollout_{n_steps}"


_LOOP = """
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
"""

_ENTRY = """
/* {name}: {n} closed-loop steps. */
static const casadi_int {name}_sp_state[3] = {{{ns}, 1, 1}};
static const casadi_int {name}_sp_xd[3] = {{3, {n1}, 1}};
static const casadi_int {name}_sp_3n[3] = {{3, {n}, 1}};
static const casadi_int {name}_sp_1n[3] = {{1, {n}, 1}};
{sp_rn}
SMCIMM_EXPORT int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw,
                         casadi_real* w, int mem) {{
  (void)mem;
  return smcimm_rollout_loop({ctrl}, {n}, arg, res, iw, w);
}}
SMCIMM_EXPORT int {name}_checkout(void) {{ return 0; }}
SMCIMM_EXPORT void {name}_release(int mem) {{ (void)mem; }}
SMCIMM_EXPORT void {name}_incref(void) {{}}
SMCIMM_EXPORT void {name}_decref(void) {{}}
SMCIMM_EXPORT casadi_int {name}_n_in(void) {{ return 7; }}
SMCIMM_EXPORT casadi_int {name}_n_out(void) {{ return {n_out}; }}
SMCIMM_EXPORT casadi_real {name}_default_in(casadi_int i) {{ (void)i; return 0; }}
SMCIMM_EXPORT const char* {name}_name_in(casadi_int i) {{
  return i >= 0 && i < 7 ? smcimm_rollout_names_in[i] : 0;
}}
SMCIMM_EXPORT const char* {name}_name_out(casadi_int i) {{
  return i >= 0 && i < {n_out} ? smcimm_rollout_names_out_{controller}[i] : 0;
}}
SMCIMM_EXPORT const casadi_int* {name}_sparsity_in(casadi_int i) {{
  switch (i) {{
    case 0: return {name}_sp_state;
    case 1: return smcimm_sp_tuning;
    case 2: return smcimm_sp_table;
    case 3: return {name}_sp_xd;
    case 4: case 5: return {name}_sp_3n;
    case 6: return {name}_sp_1n;
    default: return 0;
  }}
}}
SMCIMM_EXPORT const casadi_int* {name}_sparsity_out(casadi_int i) {{
  switch (i) {{
{out_cases}
    default: return 0;
  }}
}}
SMCIMM_EXPORT int {name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw,
                              casadi_int* sz_w) {{
  if (sz_arg) *sz_arg = 7;
  if (sz_res) *sz_res = {n_out};
  if (sz_iw) *sz_iw = SMCIMM_STEP_SZ_IW;
  if (sz_w) *sz_w = 2 * SMCIMM_NS_MAX + SMCIMM_STEP_SZ_W;
  return 0;
}}
"""
_OUT_SPARSITY = {"x": "sp_3n", "u": "sp_1n", "mu": "sp_rn", "skipped": "sp_1n"}


def _entry(controller: str, n_steps: int, n_state: int) -> str:
    name = rollout_name(controller, n_steps)
    outputs = cl.output_names(controller)
    cases = [f"    case {i}: return {name}_{_OUT_SPARSITY[o]};" for i, o in enumerate(outputs)]
    cases.append(f"    case {len(outputs)}: return {name}_sp_state;")
    sp_rn = (f"static const casadi_int {name}_sp_rn[3] = {{SMCIMM_N_MODES, {n_steps}, 1}};\n"
             if "mu" in outputs else "")
    return _ENTRY.format(name=name, n=n_steps, n1=n_steps + 1, ns=n_state, n_out=len(outputs) + 1, sp_rn=sp_rn,
                         ctrl=int(controller == "smc_imm"), controller=controller, out_cases="\n".join(cases))


def _work_sizes(functions: list[ca.Function]) -> dict[str, int]:
    closed = [f for f in functions if "_cl_" in f.name()]
    return {"arg": max(f.sz_arg() for f in closed), "res": max(f.sz_res() for f in closed),
            "iw": max(1, max(f.sz_iw() for f in closed)), "w": max(1, max(f.sz_w() for f in closed))}


def rollout_source(model: ctl.ControllerConstants) -> str:
    """Text of ``smcimm_rollout.c`` (without banner): the C loops and their external-function API."""
    r = model.n_modes
    sizes = _work_sizes(step_functions(model))
    ns = {c: cl.state_size(c, r) for c in cl.CONTROLLERS}
    names_out = [f"static const char* const smcimm_rollout_names_out_{c}[{len(cl.output_names(c)) + 1}] = "
                 "{" + ", ".join(f'"{n}"' for n in (*cl.output_names(c), "state_final")) + "};"
                 for c in cl.CONTROLLERS]
    head = [
        f"/* N-step closed loops over the CasADi closed-loop steps of {STEP_FILE}.c (C99), inlined into",
        f" * the loop; the library links this file beside {STEP_FILE}.c, which exports CasADi's entry points. */",
        private_step_include(f"{ROLLOUT_FILE}_"),
        "/* The rollouts' entry points, exported as CasADi exports its own. */",
        "#if defined(_WIN32) || defined(__WIN32__) || defined(__CYGWIN__)",
        "#define SMCIMM_EXPORT __declspec(dllexport)",
        "#elif defined(__GNUC__) && defined(GCC_HASCLASSVISIBILITY)",
        '#define SMCIMM_EXPORT __attribute__ ((visibility ("default")))', "#else", "#define SMCIMM_EXPORT",
        "#endif", "",
        f"#define SMCIMM_NS_SMC {ns['smc']}", f"#define SMCIMM_NS_IMM {ns['smc_imm']}",
        f"#define SMCIMM_NS_MAX {max(ns.values())}",
        f"#define SMCIMM_STARTED {cl.imm_state_slices(r)['started'].start}",
        f"#define SMCIMM_X {cl.imm_state_slices(r)['x'].start}",
        f"#define SMCIMM_Z_LIMIT {ctl.tuning_layout(r)['z_limit'].start}",
        f"#define SMCIMM_N_COEFFICIENTS {cl.N_COEFFICIENTS}", f"#define SMCIMM_N_MODES {r}",
        f"#define SMCIMM_N_PLANT_MODES {r}", f"#define SMCIMM_STEP_SZ_ARG {sizes['arg']}",
        f"#define SMCIMM_STEP_SZ_RES {sizes['res']}", f"#define SMCIMM_STEP_SZ_IW {sizes['iw']}",
        f"#define SMCIMM_STEP_SZ_W {sizes['w']}", "",
        f"static const casadi_int smcimm_sp_tuning[3] = {{{ctl.tuning_size(r)}, 1, 1}};",
        f"static const casadi_int smcimm_sp_table[3] = {{{cl.N_COEFFICIENTS * r}, 1, 1}};",
        'static const char* const smcimm_rollout_names_in[7] = {"state", "tuning", "table", "xd", "W", "V", '
        '"mode"};', *names_out,
    ]
    entries = [_entry(c, n, ns[c]) for c in cl.CONTROLLERS for n in ROLLOUT_CHUNKS]
    return "\n".join(head) + "\n" + _LOOP + "".join(entries)
