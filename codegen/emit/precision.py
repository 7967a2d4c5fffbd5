"""Precision of the embedded API: the settings that differ between the double and the single variant.

Every bound of the embedded C that depends on the floating-point format is here, with its reason.
The double variant keeps the bounds the numpy reference uses (``smcimm.control.smc.MAX_Z_LIMIT``);
the single variant re-derives them for IEEE-754 binary32 (FLT_MAX = 3.4e38, FLT_MIN = 1.2e-38,
FLT_EPSILON = 1.2e-7).
"""

from __future__ import annotations

from dataclasses import dataclass

from codegen.emit.firmware_kernels import float_literal

__all__ = ["EmbeddedPrecision", "DOUBLE", "SINGLE", "PRECISIONS"]


@dataclass(frozen=True)
class EmbeddedPrecision:
    """One precision of the embedded API (frozen; :data:`DOUBLE` and :data:`SINGLE`).

    Attributes
    ----------
    name : str
        ``"double"`` or ``"single"``.
    stem : str
        File stem, ``smcimm_embedded`` or ``smcimm_embedded_f32``.
    api : str
        Prefix of the C types and functions (``smcimm`` or ``smcimm_f32``).
    real : str
        C type of every real number.
    suffix : str
        Suffix of C floating constants (``""`` or ``"f"``).
    fabs : str
        C absolute-value function.
    real_max : str
        Largest finite value, as a C constant.
    max_z_limit : float
        Largest accepted ``z_limit``.
    max_z_limit_reason, row_tolerance, row_tolerance_reason : str
    min_det_r : str
        Smallest accepted ``det R`` as a C constant, or ``""`` (no check).
    note : str
        One sentence for the files' head comments.
    """

    name: str
    stem: str
    api: str
    real: str
    suffix: str
    fabs: str
    real_max: str
    max_z_limit: float
    max_z_limit_reason: str
    row_tolerance: str
    row_tolerance_reason: str
    min_det_r: str
    note: str

    def constant(self, value: float) -> str:
        """``value`` as a C constant of this precision (shortest round-trip text)."""
        if self.suffix:
            return float_literal(repr(float(value)))
        return repr(float(value))

    def default_z_limit(self, scenario_z_limit: float) -> float:
        """Default ``z_limit`` of this API: the scenario's (``model/eha/scenarios/paper.toml``, 1e6), capped
        at :attr:`max_z_limit` where that is smaller (single: 5e2), so that the default tuning is accepted."""
        return min(float(scenario_z_limit), self.max_z_limit)


DOUBLE = EmbeddedPrecision(
    name="double",
    stem="smcimm_embedded",
    api="smcimm",
    real="double",
    suffix="",
    fabs="fabs",
    real_max="1.79769313486231570815e+308",
    max_z_limit=1e10,
    max_z_limit_reason=(
        "The bound of the numpy reference: glitches up to it leave the filters finite and "
        "recoverable (tests/control/test_robustness.py); far above it the squares in the "
        "covariances overflow binary64."
    ),
    row_tolerance="1e-9",
    row_tolerance_reason="Rows written in decimal with up to 9 digits sum to 1 within it.",
    min_det_r="",
    note="Double precision (IEEE-754 binary64) throughout.",
)

SINGLE = EmbeddedPrecision(
    name="single",
    stem="smcimm_embedded_f32",
    api="smcimm_f32",
    real="float",
    suffix="f",
    fabs="fabsf",
    real_max="3.40282347e+38f",
    max_z_limit=5e2,
    max_z_limit_reason=(
        "An accepted glitch of size L enters the estimates; the modes then predict "
        "differently (their F differ by ~30 in the acceleration row) and the mixing adds "
        "that spread squared to the covariances, next to R ~ 1e-6: binary32's 7 digits "
        "do not carry that range, and where the float filters break down depends on the "
        "last bits of the tuning. With the default tuning a one-sample glitch in every "
        "component leaves them finite up to about 7e2 and not from about 8.5e2 "
        "(tests/codegen/emit/test_firmware_api_f32.py); 5e2, of either sign in any component, keeps a "
        "margin below that. 5e2 [m, m/s, m/s^2] is far beyond any physical state of "
        "the actuator."
    ),
    row_tolerance="1e-6f",
    row_tolerance_reason=(
        "A row of r float probabilities that sum to 1 in exact arithmetic sums to 1 "
        "within r/2 ulp(1) = r * 6e-8 in float; 1e-6 covers r <= 16 (1e-9, the double "
        "bound, is below float resolution and would reject every row)."
    ),
    min_det_r="1e-30f",
    note=(
        "Single precision (IEEE-754 binary32): every real is float and every operation a float "
        "operation (float constants, fabsf/sqrtf/expf, fmax and fmin by compare and select), for "
        "FPUs without double (e.g. Cortex-M4F); no double operation is compiled in. Limit of "
        "binary32: a measurement that contradicts every mode model for several samples (e.g. a "
        "velocity stuck at 100 m/s for 1 ms) can make the float filters' estimates NaN for good "
        "where double stays finite; u stays finite and mu a distribution (then the Markov "
        "prediction), but re-initialise the state (smcimm_f32_imm_init) after such a sensor fault."
    ),
)

#: Both variants, emitted by every run of the generator.
PRECISIONS = (DOUBLE, SINGLE)
