"""C sources of the controller: CasADi's CodeGenerator output and the generated rollout loop.

``smcimm_step.c/.h`` hold CasADi's entry points (steps and closed-loop steps, see :func:`step_functions`).
``smcimm_rollout.c`` holds the N-step closed loops as C loops over those steps, exposed with CasADi's
external-function API (``casadi.external`` loads them). It includes a private copy of ``smcimm_step.c`` (entry
points ``static``, internal symbols renamed), so the compiler inlines the closed-loop step into the loop,
where its argument arrays are known and CasADi's per-element null tests fold away; the shared library is both
files, ``smcimm_step.c`` exporting CasADi's entry points. One rollout entry point per controller and chunk
length (:data:`ROLLOUT_CHUNKS`); a horizon is run as a sequence of chunks, each continuing from the final
state of the previous one. A loop rather than ``mapaccum``: the mapaccum graph copies the constant inputs and
stores the accumulator history (47 doubles per step), work a plain C loop does not do. Beside the chunk
entry points, ``smcimm_measured_rollout`` (a plain C function, loaded with ctypes) runs a whole horizon in one
call and accumulates the run's metrics as it goes (``smcimm.study.metrics_in_c``).
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import casadi as ca

from codegen.design import closed_loop_graph as cl
from codegen.design import controller_graph as ctl
from codegen.emit.c_template import render

__all__ = [
    "STEP_FILE",
    "ROLLOUT_FILE",
    "ROLLOUT_CHUNKS",
    "CODEGEN_OPTIONS",
    "in_place_pairs",
    "step_functions",
    "check_in_place",
    "casadi_sources",
    "private_step_include",
    "rollout_source",
    "rollout_name",
    "explicit_truth_tests",
    "mark_unused_parameters",
]

STEP_FILE = "smcimm_step"
ROLLOUT_FILE = "smcimm_rollout"
#: Chunk lengths of the compiled rollouts (a horizon is split into its decimal digits).
ROLLOUT_CHUNKS = (10000, 1000, 100, 10, 1)
#: CasADi CodeGenerator options. No option makes CasADi's file pass ``-Wextra -Wconversion -Werror``:
#: the kernels and entry points keep unused ``iw``, ``w`` and ``mem`` parameters, and the kernels test
#: doubles for truth; :func:`casadi_sources` rewrites both (:func:`mark_unused_parameters`,
#: :func:`explicit_truth_tests`).
CODEGEN_OPTIONS = {"with_header": True, "with_export": True, "casadi_real": "double"}


def in_place_pairs() -> dict[str, tuple[tuple[str, str], ...]]:
    """Output -> input pairs that the embedded API passes as the same array, per Function name.

    The first SMC-IMM step updates y_hold in place (the IMM cycles read one state bank and write the
    other). That is valid only because every read of the input comes before every write of the
    output: :func:`check_in_place` proves it on the algorithm, and
    :func:`codegen.emit.kernel_rewrite.check_reads_before_writes` on the firmware kernel as compiled. The
    SMC step is held to the same order, although the API gives it a local output (which it then copies
    into the state and ``out->xhat``), so that its y_hold may be written in place as well.
    """
    return {"smc_imm_first": (("y_hold_next", "y_hold"),), "smc_step": (("y_hold_next", "y_hold"),)}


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
            raise RuntimeError(
                f"{function.name()}: {output} is written before the last read of {input_} "
                f"(instructions {writes[o]} < {reads[i]}); it cannot share its array"
            )


#: A double local of CasADi's SX C (``a12``) or of the rewritten firmware kernels (``v12``, ``l3``).
_DOUBLE_LOCAL = r"[alv]\d+"
#: CasADi's logical operations and selection on double locals, and their explicit comparisons.
_TRUTH_TESTS = (
    (re.compile(rf"\(({_DOUBLE_LOCAL})(&&|\|\|)({_DOUBLE_LOCAL})\)"), r"(\1!=0\2\3!=0)"),
    (re.compile(rf"\(!({_DOUBLE_LOCAL})\)"), r"(\1==0)"),
    (re.compile(rf"\(({_DOUBLE_LOCAL})\?"), r"(\1!=0?"),
)


def explicit_truth_tests(text: str) -> str:
    """CasADi's C with each double used as a truth value compared with zero instead.

    CasADi writes ``and``, ``or``, ``not`` and ``if_else_zero`` of SX values as ``(a&&b)``, ``(a||b)``,
    ``(!a)`` and ``(a?b:0)`` on double locals, which Clang's -Wfloat-conversion reports (a double
    converted to a truth value). They become ``(a!=0&&b!=0)``, ``(a!=0||b!=0)``, ``(a==0)`` and
    ``(a!=0?b:0)``: the same operations by definition (C99 6.5.3.3, 6.5.13-15: the operands "compare
    unequal to 0"; ``!E`` is ``(0==E)``), NaN included (NaN != 0 is true), so the same bits. Only
    double locals are rewritten, never CasADi's pointer tests (``arg[i]? arg[i][j] : 0``).
    """
    for pattern, replacement in _TRUTH_TESTS:
        text = pattern.sub(replacement, text)
    return text


#: The first line of a top-level function definition in CasADi's file: its name and parameters.
_DEFINITION = re.compile(r"^(?:[A-Za-z_][\w*]*[ *]+)+([A-Za-z_]\w*)\(([^()]*)\) ?\{")


def mark_unused_parameters(text: str) -> str:
    """CasADi's C with ``(void)p;`` at the start of each function for each parameter ``p`` its body
    never names (the kernels' ``iw``, ``w``, ``mem``; the ``mem`` of ``_release``): what -Wextra's
    -Wunused-parameter asks of a parameter a fixed signature keeps. A definition is its first line up
    to the line where its braces balance (CasADi's file holds no braces in strings or comments)."""
    lines, out, k = text.split("\n"), [], 0
    while k < len(lines):
        match = _DEFINITION.match(lines[k])
        if not match or match.group(1) in {"if", "for", "while", "switch"}:
            out.append(lines[k])
            k += 1
            continue
        end, depth = k, 0
        while True:
            if not lines[end].lstrip().startswith("#"):
                depth += lines[end].count("{") - lines[end].count("}")
            if depth == 0:
                break
            end += 1
        head, *rest = lines[k : end + 1]
        body = "\n".join([head.split("{", 1)[1], *rest])
        parameters = [p for p in match.group(2).split(",") if p.strip() not in ("", "void")]
        names = [p.split()[-1].lstrip("*") for p in parameters]
        unused = [n for n in names if not re.search(rf"\b{n}\b", body)]
        if unused and head.rstrip().endswith("{"):
            out += [head, "  " + " ".join(f"(void){n};" for n in unused), *rest]
        else:
            out += lines[k : end + 1]
        k = end + 1
    return "\n".join(out)


def casadi_sources(model: ctl.ControllerConstants) -> dict[str, str]:
    """CodeGenerator output (``smcimm_step.c`` and ``.h``) as text; deterministic, path-free. The source
    with its unused parameters marked and its truth tests explicit (:func:`mark_unused_parameters`,
    :func:`explicit_truth_tests`: the same operations), so that it compiles warning-free under
    ``codegen.emit.cflags.STRICT_WARNINGS``.

    Checks :func:`in_place_pairs` on every Function it emits (``RuntimeError`` if an aliasing would be
    wrong).
    """
    generator = ca.CodeGenerator(f"{STEP_FILE}.c", CODEGEN_OPTIONS)
    pairs = in_place_pairs()
    for function in step_functions(model):
        check_in_place(function, pairs.get(function.name(), ()))
        generator.add(function)
    with tempfile.TemporaryDirectory() as tmp:
        generator.generate(str(Path(tmp)) + "/")
        texts = {
            name: (Path(tmp) / name).read_text(encoding="utf-8")
            for name in (f"{STEP_FILE}.c", f"{STEP_FILE}.h")
        }
    for name, text in texts.items():
        if tmp in text:
            raise RuntimeError(f"CasADi wrote the temporary path into {name}")
    source = f"{STEP_FILE}.c"
    texts[source] = explicit_truth_tests(mark_unused_parameters(texts[source]))
    return texts


def private_step_include(prefix: str) -> str:
    """C text that includes ``smcimm_step.c`` as a private copy in the including translation unit.

    Entry points ``static`` (``CASADI_SYMBOL_EXPORT``), so the compiler may inline a step where its
    argument arrays are known and CasADi's per-element null tests fold away; internal symbols renamed
    to ``prefix`` (``CODEGEN_PREFIX``), so the file links beside a separately compiled ``smcimm_step.c``.
    Used by the rollout loops and the benchmark's plain C loop.
    """
    return render("private_step_include.c", step_file=STEP_FILE, prefix=prefix)


def rollout_name(controller: str, n_steps: int) -> str:
    """Entry point of the compiled rollout of ``n_steps`` steps."""
    return f"{controller}_rollout_{n_steps}"


_OUT_SPARSITY = {"x": "sp_3n", "u": "sp_1n", "mu": "sp_rn", "skipped": "sp_1n"}


def _entry(controller: str, n_steps: int, n_state: int) -> str:
    name = rollout_name(controller, n_steps)
    outputs = cl.output_names(controller)
    cases = [f"    case {i}: return {name}_{_OUT_SPARSITY[o]};" for i, o in enumerate(outputs)]
    cases.append(f"    case {len(outputs)}: return {name}_sp_state;")
    sp_rn = (
        f"static const casadi_int {name}_sp_rn[3] = {{SMCIMM_N_MODES, {n_steps}, 1}};\n"
        if "mu" in outputs
        else ""
    )
    return render(
        "rollout_entry.c",
        name=name,
        n=n_steps,
        n1=n_steps + 1,
        ns=n_state,
        n_out=len(outputs) + 1,
        sp_rn=sp_rn,
        ctrl=int(controller == "smc_imm"),
        controller=controller,
        out_cases="\n".join(cases),
    )


def _work_sizes(functions: list[ca.Function]) -> dict[str, int]:
    closed = [f for f in functions if "_cl_" in f.name()]
    return {
        "arg": max(f.sz_arg() for f in closed),
        "res": max(f.sz_res() for f in closed),
        "iw": max(1, max(f.sz_iw() for f in closed)),
        "w": max(1, max(f.sz_w() for f in closed)),
    }


def rollout_source(model: ctl.ControllerConstants) -> str:
    """Text of ``smcimm_rollout.c`` (without banner): the C loops and their external-function API."""
    r = model.n_modes
    sizes = _work_sizes(step_functions(model))
    ns = {c: cl.state_size(c, r) for c in cl.CONTROLLERS}
    names_out = [
        f"static const char* const smcimm_rollout_names_out_{c}[{len(cl.output_names(c)) + 1}] = "
        "{" + ", ".join(f'"{n}"' for n in (*cl.output_names(c), "state_final")) + "};"
        for c in cl.CONTROLLERS
    ]
    slices = cl.imm_state_slices(r)
    head = render(
        "rollout_head.c",
        step_file=STEP_FILE,
        private_include=private_step_include(f"{ROLLOUT_FILE}_"),
        ns_smc=ns["smc"],
        ns_imm=ns["smc_imm"],
        ns_max=max(ns.values()),
        started=slices["started"].start,
        x=slices["x"].start,
        z_limit=ctl.tuning_layout(r)["z_limit"].start,
        n_coefficients=cl.N_COEFFICIENTS,
        r=r,
        sz_arg=sizes["arg"],
        sz_res=sizes["res"],
        sz_iw=sizes["iw"],
        sz_w=sizes["w"],
        nt=ctl.tuning_size(r),
        n_table=cl.N_COEFFICIENTS * r,
        names_out="\n".join(names_out),
    )
    entries = [_entry(c, n, ns[c]) for c in cl.CONTROLLERS for n in ROLLOUT_CHUNKS]
    return head + render("rollout_measured.c") + render("rollout_loop.c") + "".join(entries)
