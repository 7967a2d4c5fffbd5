"""The embedded C API (double and single precision), the example program, the build fragments, and the
generated file set.

``smcimm_embedded.h/.c`` (double) and ``smcimm_embedded_f32.h/.c`` (single, :mod:`codegen.emit.precision`):
typed state structs, ``*_init`` and ``*_step``; C99, no heap, no mutable global state, only
``<math.h>``. Each ``.c`` file is the whole firmware controller: it holds the kernels of the four
controller steps (CasADi's C reduced to static functions by :mod:`codegen.emit.firmware_kernels`, which the
compiler inlines into the API functions, where the argument arrays are known and CasADi's per-element
null-pointer tests fold away) and exports only its API. Each file compiles on its own with ``-std=c99 -Wall
-Wextra -Wpedantic -Werror -Wmissing-prototypes`` (the single one also with ``-Wdouble-promotion
-Wfloat-conversion``), with no pragma. ``smcimm.mk`` and ``smcimm.cmake`` list the firmware files and those
flags for a Makefile or CMake build.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

from codegen.design import controller_graph as ctl
from codegen.design.tuning import default_tuning
from codegen.emit import casadi_c as cgen
from codegen.emit.c_template import render
from codegen.emit.cflags import C_STANDARD, EMBEDDED_WARNINGS, GCC_OPTIMISATION, SINGLE_WARNINGS
from codegen.emit.example import example_text
from codegen.emit.fast_exp import fast_exp_source
from codegen.emit.firmware_kernels import PLANT_HEADER, firmware_kernels, plant_header
from codegen.emit.precision import DOUBLE, PRECISIONS, SINGLE, EmbeddedPrecision
from codegen.emit.tree import banner

#: Largest accepted z_limit of the double API (the numpy reference's ``smcimm.control.smc.MAX_Z_LIMIT``,
#: not imported: the two implementations are independent; tests/control/test_robustness.py checks they agree).
MAX_Z_LIMIT = DOUBLE.max_z_limit

__all__ = [
    "MAX_Z_LIMIT",
    "EMBEDDED_HEADER",
    "EMBEDDED_SOURCE",
    "EXAMPLE_SOURCE",
    "MAKE_FRAGMENT",
    "CMAKE_FRAGMENT",
    "firmware_files",
    "embedded_header",
    "embedded_source",
    "example_source",
    "generated_files",
    "controller_outputs",
    "precision_default_tuning",
    "default_tuning_body",
]

EMBEDDED_HEADER = f"{DOUBLE.stem}.h"
EMBEDDED_SOURCE = f"{DOUBLE.stem}.c"
EXAMPLE_SOURCE = "example_main.c"
MAKE_FRAGMENT = "smcimm.mk"
CMAKE_FRAGMENT = "smcimm.cmake"


def _wrapped(text: str, first: str = "") -> str:
    """``first + text`` wrapped at 100 columns as the continuation lines of a ``/* ... */`` comment."""
    return textwrap.fill(first + text, width=100, subsequent_indent=" * ", break_on_hyphens=False)[
        len(first) :
    ]


def _short(value: float) -> str:
    """``1e10``, ``1e6``, ``1000``: a bound as the header's comments write it."""
    return f"{value:g}".replace("e+0", "e").replace("e+", "e")


def firmware_files(precision: EmbeddedPrecision = DOUBLE) -> tuple[str, str]:
    """The generated files a firmware build of ``precision`` needs: ``(source, header)``."""
    return f"{precision.stem}.c", f"{precision.stem}.h"


def _z_limit_note(mode_names: Sequence[str], precision: EmbeddedPrecision) -> str:
    """Why this API's default z_limit differs from the scenario's, if it does."""
    scenario, default = (
        default_tuning(mode_names)["z_limit"],
        precision_default_tuning(mode_names, precision)["z_limit"],
    )
    return (
        ""
        if default == scenario
        else f" (the scenario's {_short(scenario)}, capped at the largest accepted value)"
    )


def embedded_header(
    model: ctl.ControllerConstants, sample_time: float, precision: EmbeddedPrecision = DOUBLE
) -> str:
    """Text of ``smcimm_embedded.h`` or ``smcimm_embedded_f32.h`` (without banner)."""
    limits = ""
    if precision.min_det_r:
        R = default_tuning(model.mode_names)["R"]
        det_r = (
            R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1])
            - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0])
            + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0])
        )
        limits = (
            f"/* Single precision also requires det R >= {precision.min_det_r[:-1]}, so that det S = "
            "det(P + R) >= det R stays a\n * normal float (the filters divide by it); the default "
            f"R has det R = {det_r:.3g}. */\n"
        )
    return render(
        "smcimm_embedded.h",
        guard=f"{precision.stem.upper()}_H",
        api=precision.api,
        real=precision.real,
        precision_note=_wrapped(precision.note, " * "),
        T=repr(sample_time),
        r=model.n_modes,
        nt=ctl.tuning_size(model.n_modes),
        modes=", ".join(model.mode_names),
        files=", ".join(firmware_files(precision)),
        max_z_limit=_short(precision.max_z_limit),
        default_z_limit=_short(precision_default_tuning(model.mode_names, precision)["z_limit"]),
        z_limit_note=_z_limit_note(model.mode_names, precision),
        limits_note=limits,
        mu_tolerance_text=precision.row_tolerance.rstrip("f"),
    )


def precision_default_tuning(modes: int | Sequence[str], precision: EmbeddedPrecision = DOUBLE) -> dict:
    """The default tuning of the API of ``precision``: :func:`codegen.design.tuning.default_tuning` of
    ``modes`` (the mode names, or r) with ``z_limit`` capped at the precision's largest accepted value
    (:meth:`EmbeddedPrecision.default_z_limit`)."""
    tuning = default_tuning(modes)
    return {**tuning, "z_limit": precision.default_z_limit(tuning["z_limit"])}


def default_tuning_body(modes: int | Sequence[str], precision: EmbeddedPrecision = DOUBLE) -> str:
    """The statements of ``*_default_tuning``: one assignment per field of the tuning struct (a row of
    a matrix per line) with :func:`precision_default_tuning`, in constants of ``precision``. Plain
    stores of constants, so no ``memcpy`` is linked in (a struct copy would call it)."""
    t = precision_default_tuning(modes, precision)
    c = precision.constant
    lines = [f"t->{name} = {c(t[name])};" for name in ("epsilon", "u_max")]
    lines.append(" ".join(f"t->v_max[{i}] = {c(v)};" for i, v in enumerate(t["v_max"])))
    lines += [
        f"t->mu_floor = {c(t['mu_floor'])};",
        f"t->use_estimate = {int(t['use_estimate'])};",
        f"t->z_limit = {c(t['z_limit'])};",
    ]
    for name in ("transition", "Q", "R"):
        lines += [
            " ".join(f"t->{name}[{i}][{j}] = {c(v)};" for j, v in enumerate(row))
            for i, row in enumerate(t[name])
        ]
    return "\n    ".join(lines)


def _tuning_indices(n_modes: int) -> str:
    """``#define SMCIMM_<FIELD>_INDEX`` of every field but z_limit (defined beside its bound) of the packed
    tuning vector (:func:`codegen.design.controller_graph.tuning_layout`): where the firmware reads them."""
    layout = ctl.tuning_layout(n_modes)
    return "\n".join(
        f"#define SMCIMM_{name.upper()}_INDEX {s.start} /* first entry of {name} in the packed tuning */"
        for name, s in layout.items()
        if name != "z_limit"
    )


def health_terms(n_modes: int, precision: EmbeddedPrecision = DOUBLE) -> str:
    """The statements of the firmware's health check (``smcimm_imm_healthy``) that sum its terms, written
    out (no loop: the check runs at every step, and a loop over the modes costs its counter and
    addressing on a Cortex-M).

    ``total`` is the sum of the mode probabilities; ``bad`` the sum of ``|mu_j| - mu_j`` (0 iff
    ``mu_j >= 0``), ``v * 0`` over ``y_hold`` (0 iff finite) and ``|d| - d`` over the diagonal entries
    ``d = P_j[a][a]`` (0 iff finite and ``>= 0``). Every term is +-0 when its test passes and positive or
    NaN otherwise, so ``bad`` is 0 iff every test passes. (The diagonal is tested for ``>= 0`` rather
    than ``> 0``: each of the 9 entries costs an instruction less on a Cortex-M4F, and a zero variance
    is no numerical hazard, since every division is by det(P + R) >= det R.)
    """
    f, fabs = precision.suffix, precision.fabs
    mu = [f"b->mu[{j}]" for j in range(n_modes)]
    lines = [f"total = {' + '.join(mu)};"]
    lines.append("bad = " + " + ".join(f"({fabs}({m}) - {m})" for m in mu) + ";")
    held = [f"b->y_hold[{a}]" for a in range(3)]
    lines.append("bad += " + " + ".join(f"({v} * 0.0{f})" for v in held) + ";")
    for j in range(n_modes):
        for a in range(3):
            d = f"b->P[{j}][{a}][{a}]"
            lines.append(f"bad += {fabs}({d}) - {d};")
    return "\n    ".join(lines)


def embedded_source(model: ctl.ControllerConstants, precision: EmbeddedPrecision = DOUBLE) -> str:
    """Text of ``smcimm_embedded.c`` or ``smcimm_embedded_f32.c`` (without banner)."""
    kernels_text, kernels = firmware_kernels(model, precision.name)
    sizes = {k.name: (k.n_in, k.n_out) for k in kernels}
    if sizes["smc_imm_step_valid"] != sizes["smc_imm_step_held"]:
        raise RuntimeError("the valid and held SMC-IMM steps must share their argument layout")
    extra_defines = extra_checks = extra_conditions = packed_extra_conditions = ""
    if precision.min_det_r:
        extra_defines = render("det_r_guard.h", min_det_r=precision.min_det_r)
        extra_checks = render("det3.c", real=precision.real)
        extra_conditions = "\n        || !(smcimm_det3(&t->R[0][0]) >= SMCIMM_MIN_DET_R)"
        packed_extra_conditions = "\n        || !(smcimm_det3(&v[SMCIMM_R_INDEX]) >= SMCIMM_MIN_DET_R)"
    return render(
        "smcimm_embedded.c",
        header=f"{precision.stem}.h",
        api=precision.api,
        real=precision.real,
        f=precision.suffix,
        fabs=precision.fabs,
        precision_note=_wrapped(precision.note, "/* "),
        z_limit_index=ctl.tuning_layout(model.n_modes)["z_limit"].start,
        tuning_indices=_tuning_indices(model.n_modes),
        packed_extra_conditions=packed_extra_conditions,
        max_z_limit=precision.constant(precision.max_z_limit),
        max_z_limit_reason=_wrapped(precision.max_z_limit_reason, "/* Largest accepted z_limit. "),
        default_tuning=default_tuning_body(model.mode_names, precision),
        real_max=precision.real_max,
        row_tolerance=precision.row_tolerance,
        row_tolerance_reason=_wrapped(
            precision.row_tolerance_reason, "/* Tolerance on the sum of a transition row. "
        ),
        extra_defines=extra_defines,
        extra_checks=extra_checks,
        extra_conditions=extra_conditions,
        smc_n_arg=sizes["smc_step"][0],
        smc_n_res=sizes["smc_step"][1],
        first_n_arg=sizes["smc_imm_first"][0],
        first_n_res=sizes["smc_imm_first"][1],
        cycle_n_arg=sizes["smc_imm_step_valid"][0],
        cycle_n_res=sizes["smc_imm_step_valid"][1],
        fast_exp=fast_exp_source(precision),
        health_terms=health_terms(model.n_modes, precision),
        kernels=kernels_text,
    )


def example_source() -> str:
    """Text of ``example_main.c`` (without banner)."""
    return example_text()


def build_fragments() -> dict[str, str]:
    """``smcimm.mk`` and ``smcimm.cmake`` (without banner): the firmware files and their flags."""
    values = {
        "double_sources": firmware_files(DOUBLE)[0],
        "double_headers": firmware_files(DOUBLE)[1],
        "single_sources": firmware_files(SINGLE)[0],
        "single_headers": firmware_files(SINGLE)[1],
        "std": C_STANDARD,
        "warnings": " ".join(EMBEDDED_WARNINGS),
        "single_warnings": " ".join(SINGLE_WARNINGS),
        "gcc_optimisation": " ".join(GCC_OPTIMISATION),
        "example": EXAMPLE_SOURCE,
    }
    return {MAKE_FRAGMENT: render(MAKE_FRAGMENT, **values), CMAKE_FRAGMENT: render(CMAKE_FRAGMENT, **values)}


def generated_files(model: ctl.ControllerConstants, source_hash: str, sample_time: float) -> dict[str, bytes]:
    """Every controller file of ``generated/``: name -> exact bytes, each with the DO-NOT-EDIT banner.

    Parameters
    ----------
    model : ControllerConstants
    source_hash : str
    sample_time : float
        T [s] (documentation in the header).

    Returns
    -------
    dict of str -> bytes
    """
    texts = {f"{name}": text for name, text in cgen.casadi_sources(model).items()}
    texts[f"{cgen.ROLLOUT_FILE}.c"] = cgen.rollout_source(model)
    for precision in PRECISIONS:
        source, header = firmware_files(precision)
        texts[header] = embedded_header(model, sample_time, precision)
        texts[source] = embedded_source(model, precision)
    texts[EXAMPLE_SOURCE] = example_source()
    texts[PLANT_HEADER] = plant_header()
    files = {name: (banner(source_hash) + text).encode("utf-8") for name, text in texts.items()}
    for name, text in build_fragments().items():
        files[name] = (banner(source_hash, comment="#") + text).encode("utf-8")
    return dict(sorted(files.items()))


def controller_outputs(document: dict, source_hash: str) -> dict[str, bytes]:
    """Generated controller files for ``generated/`` (called by ``codegen.generate.build_outputs``).

    Parameters
    ----------
    document : dict
        Content of ``eha_matrices.json``.
    source_hash : str
        ``sha256:...`` for the banners.

    Returns
    -------
    dict of str -> bytes
    """
    return generated_files(
        ctl.ControllerConstants.from_document(document), source_hash, float(document["sample_time"])
    )
