"""The exp of the embedded API's likelihoods (template ``smcimm_embedded_exp.c``): its table and
constants, per precision.

``exp(x) = 2^m 2^(j/N) exp(r)`` with ``k = round(N x / ln2) = N m + j``, ``r = x - k ln2/N``:
a table of the N values ``2^(j/N)`` correctly rounded to the precision, the Taylor polynomial of
``exp(r) - 1`` to the degree where its truncation is below an ulp for ``|r| <= ln2/(2N)``, and
``2^m`` added to the exponent bits. Constants are exact decimal expansions rounded once to the
precision (``decimal`` at 40 digits). The settings of each precision are one :class:`ExpSettings`.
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
    fast_bound : float
        The fast range is ``-fast_bound <= x <= 0``: the result and its correction term
        ``2^m 2^(j/N) q`` normal numbers, but for the smallest q.
    zero_below : float
        Below it, ``exp(x)`` is under half the smallest subnormal and correctly rounded exp gives +0.
    zero_exponent : int
        That half subnormal is ``2^-zero_exponent``.
    max_ulp : float
        Largest error over the fast range, in ulps of the result, as ``tests/codegen/emit/test_fast_exp.py``
        measures it on a dense grid.
    uint : str
        The C unsigned type of the precision's width.
    mantissa_bits : int
        Stored mantissa bits of the precision.
    libm : str
        The C library's exp of the precision, called outside the fast range.
    """

    table_size: int
    degree: int
    fast_bound: float
    zero_below: float
    zero_exponent: int
    max_ulp: float
    uint: str
    mantissa_bits: int
    libm: str


#: Double: N = 64 and degree 5 (one product and one constant fewer per call than N = 32 needs, for
#: 256 bytes more of table); the error against the host C library's exp (itself within about 0.5
#: ulp of the exact value). Single: N = 32 and degree 3; the fast range stops at -80, as from about
#: -86.5 the correction term is subnormal and the error reached 1.25 ulp; the error against the
#: double exp of the float argument. Zero below: ln 2^-1075 = -745.13, ln 2^-150 = -103.97.
EXP_SETTINGS = {
    "double": ExpSettings(
        table_size=64,
        degree=5,
        fast_bound=704.0,
        zero_below=-745.2,
        zero_exponent=1075,
        max_ulp=1.0,
        uint="uint64_t",
        mantissa_bits=52,
        libm="exp",
    ),
    "single": ExpSettings(
        table_size=32,
        degree=3,
        fast_bound=80.0,
        zero_below=-104.0,
        zero_exponent=150,
        max_ulp=1.02,
        uint="uint32_t",
        mantissa_bits=23,
        libm="expf",
    ),
}


def exp_table(precision: EmbeddedPrecision) -> list[float]:
    """``2^(j/N)``, j = 0..N-1 (N = the precision's ``table_size``), correctly rounded to ``precision``
    (as Python floats)."""
    getcontext().prec = _DIGITS
    size = EXP_SETTINGS[precision.name].table_size
    values = [Decimal(2) ** (Decimal(j) / size) for j in range(size)]
    if precision.name == "single":
        return [float(np.float32(str(v))) for v in values]
    return [float(v) for v in values]


def _rounded(value: Decimal, precision: EmbeddedPrecision) -> float:
    return float(np.float32(str(value))) if precision.name == "single" else float(value)


def _split_ln2(precision: EmbeddedPrecision, settings: ExpSettings) -> tuple[float, float]:
    """ln2/N = hi + lo with hi's low bits zero, so that k * hi is exact for |k| <= N fast_bound/ln2 + 1."""
    getcontext().prec = _DIGITS
    ln2_n = Decimal(2).ln() / settings.table_size
    k_bits = math.ceil(math.log2(settings.table_size * settings.fast_bound / math.log(2) + 2))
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
        fast_bound=c(settings.fast_bound),
        libm=settings.libm,
        shift_exponent=mantissa_bits,
        n_over_ln2=c(_rounded(size / Decimal(2).ln(), precision)),
        shift=c(shift),
        zero_bits=zero_bits,
        ln2_hi=c(hi),
        ln2_lo=c(lo),
        exponent_shift=mantissa_bits - index_bits,
        max_ulp=settings.max_ulp,
        f=precision.suffix,
        zero_below=c(settings.zero_below),
        zero_exponent=settings.zero_exponent,
    )
