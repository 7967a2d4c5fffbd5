"""The exp of the embedded API's likelihoods (template ``smcimm_embedded_exp.c``): its table and
constants, per precision.

``exp(x) = 2^m 2^(j/N) exp(r)`` with ``k = round(N x / ln2) = N m + j``, ``r = x - k ln2/N``:
a table of the N values ``2^(j/N) 2^S`` correctly rounded to the precision, the Taylor polynomial of
``exp(r) - 1`` to the degree where its truncation is below an ulp for ``|r| <= ln2/(2N)``, ``2^m``
added to the exponent bits and the product by ``2^-S`` last, so that every intermediate is a normal
number and only the result meets the subnormal grid. The argument is clamped below (a select) where
the result rounds to 0: the same instructions for every argument, NaN included. Constants are exact
decimal expansions rounded once to the precision (``decimal`` at 40 digits). The settings of each
precision are one :class:`ExpSettings`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from decimal import Decimal, getcontext
from fractions import Fraction

import numpy as np

from codegen.emit.c_template import render
from codegen.emit.precision import EmbeddedPrecision

__all__ = ["ExpSettings", "EXP_SETTINGS", "fast_exp_source", "exp_table"]

_DIGITS = 40


@dataclass(frozen=True)
class ExpSettings:
    """The exp of one precision.

    Attributes
    ----------
    table_size : int
        N, the entries of the table of ``2^(j/N)`` (a power of two).
    degree : int
        Degree of the Taylor polynomial of ``exp(r) - 1``, ``|r| <= ln2/(2N)``.
    scale : int
        S: the table holds ``2^(j/N) 2^S`` and the result is multiplied by ``2^-S``, so that
        ``2^(m + S) 2^(j/N)`` is a normal number for every m down to the clamp.
    zero_below : float
        The clamp: arguments below it are replaced by it (a select). ``exp(zero_below)`` is under half
        the smallest subnormal, so the result there is +0, as correctly rounded exp gives.
    zero_exponent : int
        That half subnormal is ``2^-zero_exponent``.
    max_ulp : float
        Largest error where the result is a normal number, in ulps of the result, as
        ``tests/codegen/emit/test_fast_exp.py`` measures it on a dense grid.
    max_subnormal_ulp : float
        Largest error where the result is subnormal, in units of the smallest subnormal (the same test).
    uint : str
        The C unsigned type of the precision's width.
    mantissa_bits : int
        Stored mantissa bits of the precision.
    libm : str
        The C library's exp of the precision (``-DSMCIMM_LIBM_EXP``).
    """

    table_size: int
    degree: int
    scale: int
    zero_below: float
    zero_exponent: int
    max_ulp: float
    max_subnormal_ulp: float
    uint: str
    mantissa_bits: int
    libm: str

    @property
    def normal_bound(self) -> float:
        """ln of the smallest normal number: the result is normal for ``x >= normal_bound``."""
        return (-1022.0 if self.mantissa_bits == 52 else -126.0) * math.log(2.0)

    @property
    def positive_bound(self) -> float:
        """Largest x > 0 (outside the domain) still correct: ``2^(m + S)`` must stay finite and
        ``k ln2/N`` exact in its high part (``|x| <= -zero_below``)."""
        max_exponent = 1023 if self.mantissa_bits == 52 else 127
        return min(-self.zero_below, (max_exponent - self.scale - 1) * math.log(2.0))


#: Double: N = 64 and degree 5 (one product and one constant fewer per call than N = 32 needs, for
#: 256 bytes more of table); the error against the host C library's exp (itself within about 0.5
#: ulp of the exact value). Single: N = 32 and degree 3; the error against the double exp of the float
#: argument. S = 64 in both: the clamp's m is -1076 (double) and -151 (single), so 2^(m + S) is
#: normal with 10 (double) and 61 (single) binades to spare, and the product y q of the polynomial's
#: correction stays normal but for the smallest q. Clamp: ln 2^-1075 = -745.13, ln 2^-150 = -103.97.
EXP_SETTINGS = {
    "double": ExpSettings(
        table_size=64,
        degree=5,
        scale=64,
        zero_below=-745.2,
        zero_exponent=1075,
        max_ulp=1.0,
        max_subnormal_ulp=1.5,
        uint="uint64_t",
        mantissa_bits=52,
        libm="exp",
    ),
    "single": ExpSettings(
        table_size=32,
        degree=3,
        scale=64,
        zero_below=-104.0,
        zero_exponent=150,
        max_ulp=1.04,
        max_subnormal_ulp=1.5,
        uint="uint32_t",
        mantissa_bits=23,
        libm="expf",
    ),
}


def exp_table(precision: EmbeddedPrecision) -> list[float]:
    """``2^(j/N) 2^S``, j = 0..N-1 (N = the precision's ``table_size``, S its ``scale``), correctly
    rounded to ``precision`` (as Python floats)."""
    getcontext().prec = _DIGITS
    settings = EXP_SETTINGS[precision.name]
    size = settings.table_size
    values = [Decimal(2) ** (Decimal(j) / size + settings.scale) for j in range(size)]
    if precision.name == "single":
        return [float(np.float32(str(v))) for v in values]
    return [float(v) for v in values]


def _rounded(value: Decimal, precision: EmbeddedPrecision) -> float:
    return float(np.float32(str(value))) if precision.name == "single" else float(value)


def _split_ln2(precision: EmbeddedPrecision, settings: ExpSettings) -> tuple[float, float]:
    """ln2/N = hi + lo with hi's low bits zero, so that k * hi is exact for |k| <= N |zero_below|/ln2 + 1."""
    getcontext().prec = _DIGITS
    ln2_n = Decimal(2).ln() / settings.table_size
    k_bits = math.ceil(math.log2(settings.table_size * -settings.zero_below / math.log(2) + 2))
    keep = settings.mantissa_bits + 1 - k_bits
    exponent = math.floor(math.log2(float(ln2_n)))
    quantum = Fraction(2) ** (exponent - keep + 1)
    hi = Fraction(ln2_n) // quantum * quantum
    lo = Decimal(ln2_n) - Decimal(hi.numerator) / Decimal(hi.denominator)
    return float(hi), _rounded(lo, precision)


def _polynomial(precision: EmbeddedPrecision, degree: int) -> str:
    """C text of ``(exp(r) - 1 - r) / r^2`` to ``degree`` in Horner form."""
    c = precision.constant
    coefficients = [_rounded(Decimal(1) / math.factorial(n), precision) for n in range(2, degree + 1)]
    poly = c(coefficients[-1])
    for coefficient in reversed(coefficients[:-1]):
        # Every product parenthesised (MISRA C:2012 rule 12.1): the same expression as without.
        poly = f"{c(coefficient)} + (r * ({poly}))" if "+" in poly else f"{c(coefficient)} + (r * {poly})"
    return poly


def fast_exp_source(precision: EmbeddedPrecision) -> str:
    """C text of ``smcimm_exp`` for ``precision`` (template ``smcimm_embedded_exp.c``)."""
    settings = EXP_SETTINGS[precision.name]
    size, mantissa_bits = settings.table_size, settings.mantissa_bits
    c = precision.constant
    getcontext().prec = _DIGITS
    shift = 1.5 * 2.0**mantissa_bits
    dtype, udtype = (np.float32, np.uint32) if precision.name == "single" else (np.float64, np.uint64)
    shift_bits = int(np.array(shift, dtype).view(udtype))
    zero_bits = (shift_bits & -shift_bits).bit_length() - 1
    index_bits = size.bit_length() - 1
    if (
        size != 1 << index_bits
        or zero_bits < index_bits
        or zero_bits + mantissa_bits - index_bits < 8 * dtype().itemsize
    ):
        raise ValueError("the shift constant's bits must leave k mod N and shift out of the exponent field")
    hi, lo = _split_ln2(precision, settings)
    r_max = math.log(2) / (2 * size)
    digits = 2 * dtype().itemsize
    table = [f"0x{int(np.array(v, dtype).view(udtype)):0{digits}x}u" for v in exp_table(precision)]
    return render(
        "smcimm_embedded_exp.c",
        real=precision.real,
        uint=settings.uint,
        size=size,
        mask=size - 1,
        table=",\n    ".join(", ".join(table[i : i + 4]) for i in range(0, size, 4)),
        degree=settings.degree,
        poly=_polynomial(precision, settings.degree),
        truncation=f"{r_max ** (settings.degree + 1) / math.factorial(settings.degree + 1):.0e}",
        scale=settings.scale,
        unscale=c(2.0**-settings.scale),
        libm=settings.libm,
        shift_exponent=mantissa_bits,
        n_over_ln2=c(_rounded(size / Decimal(2).ln(), precision)),
        shift=c(shift),
        zero_bits=zero_bits,
        ln2_hi=c(hi),
        ln2_lo=c(lo),
        exponent_shift=mantissa_bits - index_bits,
        max_ulp=settings.max_ulp,
        max_subnormal_ulp=settings.max_subnormal_ulp,
        normal_bound=f"{settings.normal_bound:.2f}",
        positive_bound=f"{settings.positive_bound:.0f}",
        zero_below=c(settings.zero_below),
        zero_exponent=settings.zero_exponent,
    )
