"""The firmware kernels: CasADi's C for the four controller steps, reduced to what a firmware build needs.

CasADi's CodeGenerator writes, per Function, a kernel ``static int casadi_fN(arg, res, iw, w, mem)``
plus an external-function API (exported entry point, ``_n_in``, ``_sparsity_in``, ``_work``, ...) and
global helpers (``casadi_fabs``, ...). CasADi 3.8.2 has no option that drops the API or the unused
``iw``, ``w``, ``mem`` parameters, so that file does not pass ``-Wextra -Werror`` on its own. The
embedded API needs only the kernels, so this module rewrites CasADi's output into C that does:

1. the helpers CasADi emitted (only the ones the kernels call) become ``static``; in the single
   variant, ``casadi_fmax`` and ``casadi_fmin``, which call C99 ``fmaxf``/``fminf``, are replaced by
   compare-and-select definitions of the same C99 semantics (template ``smcimm_embedded_minmax.c``,
   :func:`inline_min_max`): newlib implements ``fmaxf``/``fminf`` out of line (a ``__fpclassifyf``
   call per argument), and a single-precision FPU such as the Cortex-M4F's has no instruction for
   them. The double variant keeps ``fmax``/``fmin``, which GCC compiles to one ``vmaxnm``/``vminnm``
   on double-precision FPUs that have it (Cortex-M7's FPv5; shorter than compare and select);
2. each kernel becomes ``static int smcimm_kernel_<name>(const casadi_real** arg, casadi_real** res)``:
   ``iw``, ``w`` and ``mem`` are dropped after checking that the body never names them (SX kernels
   keep their work in locals), and that it reads and writes only ``arg[0..n_in-1]`` and
   ``res[0..n_out-1]`` and calls no other kernel;
3. the API, the sparsity patterns and CasADi's preprocessor prologue are left out.

The kernel bodies are CasADi's statements (:mod:`codegen.emit.kernel_rewrite` writes them in single
assignment, merges CasADi's two-sided selections and, in the IMM cycles, reads far values again), so
the double kernels compute what ``smcimm_step.c`` computes: bit for bit up to the sign of a zero when
built with ``SMCIMM_LIBM_EXP``, within 1e-12 relative with the file's own ``exp`` (tested).
:func:`single_precision` rewrites them for ``float``: see there. Every check raises
:class:`FirmwareRewriteError`, so an unexpected CasADi output stops the generator instead of emitting wrong C.

The plant step has a kernel too (:func:`plant_header`, ``smcimm_plant.h``): the kernel of
:func:`codegen.design.closed_loop_graph.plant_step_function` (``model.coefficient_step`` on symbols),
reduced the same way to a ``static`` function without null-array tests, in ``double`` and with its own
names, so that it can be included beside the float firmware API (whose ``casadi_real`` is ``float``). The
single-precision closed loop of the simulation (``smcimm/sim/compiled/c/f32_rollout.c``) includes it; the
double rollouts inline the same graph through the closed-loop steps, so both precisions advance the plant
with the same statements.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from codegen.design import closed_loop_graph as cl
from codegen.design import controller_graph as ctl
from codegen.emit.c_template import render
from codegen.emit.casadi_c import explicit_truth_tests, in_place_pairs
from codegen.emit.kernel_rewrite import check_reads_before_writes, merged_kernel, reload_inputs
from model import COEFFICIENT_NAMES

__all__ = [
    "FIRMWARE_STEPS",
    "PLANT_HEADER",
    "PLANT_FUNCTION",
    "plant_header",
    "FirmwareRewriteError",
    "Kernel",
    "firmware_step_functions",
    "casadi_text",
    "extract_kernels",
    "inline_min_max",
    "single_precision",
    "float_literal",
    "firmware_kernels",
    "kernel_name",
]

#: The controller steps the embedded API calls, in file order.
FIRMWARE_STEPS = ("smc_step", "smc_imm_first", "smc_imm_step_valid", "smc_imm_step_held")

#: Double math functions and their float counterparts (C99 <math.h>), the only ones a kernel may call.
_MATH = {"fabs": "fabsf", "sqrt": "sqrtf", "exp": "expf", "fmin": "fminf", "fmax": "fmaxf"}
#: CasADi helpers the kernels may call (their definitions are taken from CasADi's output).
_HELPERS = ("casadi_fabs", "casadi_fmax", "casadi_fmin", "casadi_sq", "casadi_sign")
#: A C floating constant as CasADi prints them (``2.``, ``5.0000000000000000e-01``); never part of an
#: identifier (``a05``) or an integer index (``arg[2]``).
_FLOAT_CONSTANT = re.compile(
    r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])"
)
_KERNEL_HEAD = re.compile(
    r"^static int (casadi_f\d+)\(const casadi_real\*\* arg, casadi_real\*\* res, "
    r"casadi_int\* iw, casadi_real\* w, int mem\) \{$"
)
_ENTRY = re.compile(
    r"^CASADI_SYMBOL_EXPORT int (\w+)\(const casadi_real\*\* arg, casadi_real\*\* res, "
    r"casadi_int\* iw, casadi_real\* w, int mem\)\{\n  return (casadi_f\d+)\(arg, res, iw, w, mem\);",
    re.M,
)
_HELPER_HEAD = re.compile(r"^casadi_real (casadi_\w+)\(")


class FirmwareRewriteError(RuntimeError):
    """CasADi's output is not of the form the rewrite was written for."""


@dataclass(frozen=True)
class Kernel:
    """One rewritten kernel.

    Attributes
    ----------
    name : str
        Name of the CasADi Function (e.g. ``"smc_imm_step_valid"``).
    n_in, n_out : int
        Lengths of the ``arg`` and ``res`` arrays it reads.
    text : str
        C definition, ``static int smcimm_kernel_<name>(arg, res) {...}``.
    """

    name: str
    n_in: int
    n_out: int
    text: str


def kernel_name(function_name: str) -> str:
    """C name of the rewritten kernel of a CasADi Function."""
    return f"smcimm_kernel_{function_name}"


def firmware_step_functions(model: ctl.ControllerConstants) -> list[ca.Function]:
    """The CasADi Functions of :data:`FIRMWARE_STEPS` (no plant, no closed loop)."""
    return [
        ctl.smc_step_function(model),
        ctl.smc_imm_first_function(model),
        ctl.smc_imm_step_by_mode_function(model, "valid"),
        ctl.smc_imm_step_by_mode_function(model, "held"),
    ]


def casadi_text(functions: list[ca.Function]) -> str:
    """CasADi's C for ``functions`` (double precision, no header), as text."""
    generator = ca.CodeGenerator(
        "smcimm_firmware.c", {"with_header": False, "with_export": True, "casadi_real": "double"}
    )
    for function in functions:
        generator.add(function)
    with tempfile.TemporaryDirectory() as tmp:
        generator.generate(str(Path(tmp)) + "/")
        return (Path(tmp) / "smcimm_firmware.c").read_text(encoding="utf-8")


def _blocks(text: str, head: re.Pattern) -> dict[str, str]:
    """Top-level definitions whose first line matches ``head`` (group 1: the name), by name; a definition
    ends where its braces balance (CasADi's kernels and helpers hold no braces in strings)."""
    lines, found, k = text.splitlines(), {}, 0
    while k < len(lines):
        match = head.match(lines[k])
        if not match:
            k += 1
            continue
        depth, start = 0, k
        while True:
            if not lines[k].lstrip().startswith("#"):
                depth += lines[k].count("{") - lines[k].count("}")
            k += 1
            if depth == 0 and "{" in "".join(lines[start:k]):
                break
            if k >= len(lines):
                raise FirmwareRewriteError(f"{match.group(1)}: unbalanced braces in CasADi's output")
        found[match.group(1)] = "\n".join(lines[start:k]) + "\n"
    return found


def extract_kernels(text: str, functions: list[ca.Function]) -> tuple[list[str], list[Kernel]]:
    """The helpers (made ``static``) and the rewritten kernels of CasADi's output ``text``.

    Raises
    ------
    FirmwareRewriteError
        A Function has no kernel, a kernel names ``iw``, ``w`` or ``mem``, indexes ``arg``/``res``
        beyond its Function's inputs/outputs, or calls something other than a helper or
        :data:`_MATH`.
    """
    entries = dict(_ENTRY.findall(text))
    bodies = _blocks(text, _KERNEL_HEAD)
    helpers = _blocks(text, _HELPER_HEAD)
    kernels = []
    for function in functions:
        name = function.name()
        if name not in entries or entries[name] not in bodies:
            raise FirmwareRewriteError(f"{name}: no kernel in CasADi's output")
        head, body = bodies[entries[name]].split("\n", 1)
        if re.search(r"\b(iw|w|mem)\b", body):
            raise FirmwareRewriteError(f"{name}: the kernel uses iw, w or mem; it cannot drop them")
        for array, size in (("arg", function.n_in()), ("res", function.n_out())):
            indices = [int(i) for i in re.findall(rf"\b{array}\[(\d+)\]", body)]
            if indices and max(indices) >= size:
                raise FirmwareRewriteError(f"{name}: {array}[{max(indices)}] beyond its {size} entries")
        calls = set(re.findall(r"\b([A-Za-z_]\w*)\(", body))
        if not calls <= set(_HELPERS) | set(_MATH):
            raise FirmwareRewriteError(f"{name}: calls {sorted(calls - set(_HELPERS) - set(_MATH))}")
        signature = f"static int {kernel_name(name)}(const casadi_real** arg, casadi_real** res) {{"
        kernels.append(Kernel(name, function.n_in(), function.n_out(), f"/* {name} */\n{signature}\n{body}"))
    used = set().union(*(re.findall(r"\b(casadi_\w+)\(", k.text) for k in kernels))
    if not used <= set(helpers):
        raise FirmwareRewriteError(f"helpers {sorted(used - set(helpers))} not defined in CasADi's output")
    static_helpers = ["static " + helpers[h] for h in helpers if h in used]
    return static_helpers, kernels


#: CasADi's helpers that call C99 fmax/fmin, as CasADi 3.8 emits them (after ``static``), by name.
_MIN_MAX_CALLS = {"casadi_fmax": "return fmax(x, y);", "casadi_fmin": "return fmin(x, y);"}


def inline_min_max(helpers: list[str]) -> list[str]:
    """``helpers`` with CasADi's ``casadi_fmax``/``casadi_fmin`` replaced by compare and select.

    The replacements (template ``smcimm_embedded_minmax.c``) return what C99 ``fmax``/``fmin`` return
    for every pair of arguments: a NaN is ignored, and a tie gives ``y``, as newlib's and glibc's
    x86-64 implementations do (tests/codegen/emit/test_firmware_kernels.py compares them with the host's
    libm on every pair of special values). Only the sign of a zero tie (+0 against -0) is left to the
    implementation by C99; the kernels pass such a tie only as ``fmax(mu_i, mu_floor)`` with
    ``mu_i = +0`` and a tuning ``mu_floor = -0``, where newlib and glibc x86-64 give ``y`` too.

    Raises
    ------
    FirmwareRewriteError
        A helper of that name does not call ``fmax``/``fmin`` as expected.
    """
    comment, *definitions = re.split(r"\n(?=static )", render("smcimm_embedded_minmax.c"))
    replacements = {
        _HELPER_HEAD.match(d.removeprefix("static ")).group(1): d.strip() + "\n" for d in definitions
    }
    out, commented = [], False
    for helper in helpers:
        name = _HELPER_HEAD.match(helper.removeprefix("static ")).group(1)
        if name not in _MIN_MAX_CALLS:
            out.append(helper)
            continue
        if _MIN_MAX_CALLS[name] not in helper:
            raise FirmwareRewriteError(f"{name}: CasADi's helper does not {_MIN_MAX_CALLS[name]}")
        out.append(replacements[name] if commented else comment + "\n" + replacements[name])
        commented = True
    return out


def float_literal(constant: str) -> str:
    """The C float constant with exactly the value ``(float)`` gives CasADi's double constant.

    The shortest decimal that reads back as that float32 (numpy's round-trip repr), with an ``f``
    suffix: ``"5.0000000000000000e-01"`` -> ``"0.5f"``, ``"1.0000000000000000e-04"`` -> ``"0.0001f"``.
    Converting the double constant (not the decimal text) to float is what a ``float`` variable
    assigned from it would hold.

    Raises
    ------
    FirmwareRewriteError
        The constant overflows float.
    """
    with np.errstate(over="ignore"):
        value = np.float32(float(constant))
    if not np.isfinite(value):
        raise FirmwareRewriteError(f"constant {constant} is not finite in single precision")
    if value == 0 or 1e-4 <= abs(value) < 1e7:
        text = np.format_float_positional(value, unique=True, trim="0")
    else:
        text = np.format_float_scientific(value, unique=True, trim="0")
    if np.float32(text) != value:
        raise FirmwareRewriteError(f"constant {constant}: {text} does not read back as the same float")
    return text + "f"


def single_precision(text: str) -> str:
    """C text of double kernels or helpers rewritten for ``casadi_real = float`` with no double operation.

    Every floating constant becomes a float constant (:func:`float_literal`) and every math call its
    float function (``fabs`` -> ``fabsf``, ``sqrt`` -> ``sqrtf``, ``exp`` -> ``expf``, ``fmin`` ->
    ``fminf``, ``fmax`` -> ``fmaxf``); nothing else changes. With ``casadi_real`` defined as ``float``
    the kernels then evaluate every operation in float (C99 6.3.1.8: float op float is float), the
    arithmetic a ``-Dcasadi_real=float`` build of CasADi's file would do but for the double constants
    and math calls that build leaves in.
    """
    text = _FLOAT_CONSTANT.sub(lambda m: float_literal(m.group(1)), text)
    return re.sub(r"(?<![\w])(" + "|".join(_MATH) + r")\(", lambda m: _MATH[m.group(1)] + "(", text)


#: The kernels whose outputs overlap none of their inputs in the embedded API (the IMM cycles, which
#: read one state bank and write the other): :func:`codegen.emit.kernel_rewrite.reload_inputs` applies.
BANKED_STEPS = ("smc_imm_step_valid", "smc_imm_step_held")


#: Outputs of the IMM cycles that the embedded API also wants in a second array: ``mu_next`` (into
#: ``out->mu``) and ``u`` (into the new state bank's ``u_prev``), as ``res[n_out]`` and ``res[n_out + 1]``.
MIRRORED_OUTPUTS = ("mu_next", "u")


def _kernel_text(kernel: Kernel, function: ca.Function) -> str:
    """A kernel's C as the embedded API compiles it: no null-array tests, two-sided selections merged,
    values read again in the IMM cycles and :data:`MIRRORED_OUTPUTS` stored twice
    (:mod:`codegen.emit.kernel_rewrite`), ``exp`` as the file's ``smcimm_exp``, doubles used as truth
    values compared with zero (:func:`codegen.emit.casadi_c.explicit_truth_tests`: the same operations)."""
    if kernel.name in BANKED_STEPS:
        mirrors = {
            function.name_out().index(name): kernel.n_out + k for k, name in enumerate(MIRRORED_OUTPUTS)
        }
        text = reload_inputs(kernel.text, mirrors=mirrors)
    else:
        text = merged_kernel(kernel.text)
        pairs = in_place_pairs().get(kernel.name, ())
        check_reads_before_writes(
            text, [(function.index_out(o), function.index_in(i)) for o, i in pairs], kernel.name
        )
    return explicit_truth_tests(re.sub(r"(?<![\w])exp\(", "smcimm_exp(", text))


def firmware_kernels(model: ctl.ControllerConstants, precision: str = "double") -> tuple[str, list[Kernel]]:
    """C text of the helpers and kernels of :data:`FIRMWARE_STEPS` for ``precision`` ("double" or
    "single"), and the kernels (names and ``arg``/``res`` sizes). The kernels call ``smcimm_exp``
    (:mod:`codegen.emit.fast_exp`), which the embedded source defines before them."""
    functions = firmware_step_functions(model)
    helpers, kernels = extract_kernels(casadi_text(functions), functions)
    text = "\n".join(_kernel_text(k, f) for k, f in zip(kernels, functions))
    if precision == "single":
        return single_precision("\n".join(inline_min_max(helpers)) + "\n" + text), kernels
    if precision != "double":
        raise ValueError(f"precision: expected 'double' or 'single', got {precision!r}")
    return "\n".join(helpers) + "\n" + text, kernels


PLANT_HEADER = "smcimm_plant.h"
#: The C function of the header: ``int smcimm_plant_step(const double **arg, double **res)``.
PLANT_FUNCTION = "smcimm_plant_step"
#: CasADi's names in the kernel and the header's own.
_RENAMES = {"casadi_real": "double", "casadi_sign": "smcimm_plant_sign"}


def plant_header() -> str:
    """Text of :data:`PLANT_HEADER` (without banner)."""
    function = cl.plant_step_function()
    helpers, (kernel,) = extract_kernels(casadi_text([function]), [function])
    text = explicit_truth_tests(merged_kernel(kernel.text))
    text = text.replace(kernel_name(function.name()), PLANT_FUNCTION)
    # static inline: a file that includes the header and calls neither is not warned of unused functions.
    text = text.replace("static int ", "static inline int ", 1)
    helpers_text = "\n".join(h.replace("static ", "static inline ", 1) for h in helpers)
    for old, new in _RENAMES.items():
        text, helpers_text = (re.sub(rf"\b{old}\b", new, t) for t in (text, helpers_text))
    return render(
        PLANT_HEADER,
        coefficients=", ".join(COEFFICIENT_NAMES),
        n_coefficients=len(COEFFICIENT_NAMES),
        helpers=helpers_text.rstrip("\n"),
        kernel=text,
    )
