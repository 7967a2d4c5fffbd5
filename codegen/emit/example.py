"""Text of ``generated/example_main.c``: a short, deterministic closed loop on the embedded API.

Its plant is the linear model of the generated matrices (``eha_matrices.h``): mode 0 until
:data:`FAULT_STEP`, then mode 1; the measurement is the true state except for a lost velocity
measurement (NaN) at :data:`NAN_STEP`. The desired trajectory is a ramp. Every printed number uses
``%.17g`` so that the test (tests/codegen/emit/test_firmware_api.py) can compare it exactly with Python.
"""

from __future__ import annotations

from codegen.emit.c_template import render

__all__ = ["STEPS", "FAULT_STEP", "NAN_STEP", "INITIAL_STATE", "example_text", "desired"]

STEPS = 40
FAULT_STEP = 20
NAN_STEP = 10
INITIAL_STATE = (0.0702, 0.0, 0.0)


def desired(k: int, sample_time: float) -> tuple[float, float, float]:
    """The example's desired state at step k (same arithmetic as the C function)."""
    return (0.07 + 0.01 * (k * sample_time), 0.01, 0.0)


def example_text() -> str:
    """Text of ``example_main.c`` (without banner), from the template ``templates/example_main.c``."""
    x0 = {f"x0_{i}": repr(v) for i, v in enumerate(INITIAL_STATE)}
    return render("example_main.c", steps=STEPS, fault_step=FAULT_STEP, nan_step=NAN_STEP, **x0)
