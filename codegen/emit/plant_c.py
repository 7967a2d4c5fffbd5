"""``smcimm_plant.h``: the plant step as C, emitted from the CasADi graph (not typed by hand).

The kernel of :func:`codegen.design.closed_loop_graph.plant_step_function` (``model.coefficient_step``
on symbols) as CasADi's CodeGenerator writes it, reduced by :mod:`codegen.emit.firmware_kernels` to a
``static`` function without null-array tests (:func:`codegen.emit.kernel_rewrite.merged_kernel`), in
``double`` and with its own names, so that it can be included beside the float firmware API (whose
``casadi_real`` is ``float``). The single-precision closed loop of the simulation
(``smcimm/sim/compiled/c/f32_rollout.c``) includes it; the double rollouts inline the same graph through
the closed-loop steps, so both precisions advance the plant with the same statements.
"""

from __future__ import annotations

import re

from codegen.design import closed_loop_graph as cl
from codegen.emit.c_template import render
from codegen.emit.firmware_kernels import casadi_text, extract_kernels, kernel_name
from codegen.emit.kernel_rewrite import merged_kernel
from model import COEFFICIENT_NAMES

__all__ = ["PLANT_HEADER", "PLANT_FUNCTION", "plant_header"]

PLANT_HEADER = "smcimm_plant.h"
#: The C function of the header: ``int smcimm_plant_step(const double **arg, double **res)``.
PLANT_FUNCTION = "smcimm_plant_step"
#: CasADi's names in the kernel and the header's own.
_RENAMES = {"casadi_real": "double", "casadi_sign": "smcimm_plant_sign"}


def plant_header() -> str:
    """Text of :data:`PLANT_HEADER` (without banner)."""
    function = cl.plant_step_function()
    helpers, (kernel,) = extract_kernels(casadi_text([function]), [function])
    text = merged_kernel(kernel.text).replace(kernel_name(function.name()), PLANT_FUNCTION)
    helpers_text = "\n".join(helpers)
    for old, new in _RENAMES.items():
        text, helpers_text = (re.sub(rf"\b{old}\b", new, t) for t in (text, helpers_text))
    return render(
        PLANT_HEADER,
        coefficients=", ".join(COEFFICIENT_NAMES),
        n_coefficients=len(COEFFICIENT_NAMES),
        helpers=helpers_text.rstrip("\n"),
        kernel=text,
    )
