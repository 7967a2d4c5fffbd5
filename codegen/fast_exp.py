"""The exp of the embedded API's likelihoods (template ``smcimm_embedded_exp.c``): its table and
constants, per precision.

``exp(x) = 2^m 2^(j/32) exp(r)`` with ``k = round(32 x / ln2) = 32 m + j``, ``r = x - k ln2/32``:
a table of the 32 values ``2^(j/32)`` correctly rounded to the precision, the Taylor polynomial of
``exp(r) - 1`` to the degree where its truncation is far below an ulp for ``|r| <= ln2/64``, and
``2^m`` added to the exponent bits. Constants are exact decimal expansions rounded once to the
precision (``decimal`` at 40 digits).
"""

from __future__ import annotations

import math
from decimal import Decimal, getcontext
from fractions import Fraction

import numpy as np

from codegen.ctemplate import render
from codegen.precision import EmbeddedPrecision

__all__ = ["EXP_TABLE_SIZE", "FAST_RANGE", "MAX_ULP", "fast_exp_source", "exp_table"]

EXP_TABLE_SIZE = 32
_DIGITS = 40
#: The fast range is -FAST_RANGE <= x <= 0, per precision: the result and 2^m 2^(j/N) q (its
#: correction term) normal numbers, but for the smallest q; single stops at -80, as from about -86.5
#: the correction term is subnormal and the error reached 1.25 ulp.
FAST_RANGE = {"double": 704.0, "single": 80.0}
#: Below these x, exp(x) < 2^-1075 (double) or 2^-150 (single), half the smallest subnormal, and
#: correctly rounded exp gives +0 (ln 2^-1075 = -745.13, ln 2^-150 = -103.97).
_ZERO_BELOW = {"double": -745.2, "single": -104.0}
#: Largest error over the fast range's x <= 0, in ulps of the result, as tests/test_firmware_exp.py
#: measures it on a dense grid: against the host C library's exp (double; that exp is itself within
#: about 0.5 ulp of the exact value) and against the double exp of the float argument (single).
MAX_ULP = {"double": 1.0, "single": 1.02}
#: Per precision: Taylor degree, bound of the fast range of |x| (the result a normal number), the C
#: unsigned type of the precision's width, mantissa bits.
_SETTINGS = {"double": (6, FAST_RANGE["double"], "uint64_t", 52), "single": (3, FAST_RANGE["single"], "uint32_t", 23)}


def exp_table(precision: EmbeddedPrecision) -> list[float]:
    """``2^(j/32)``, j = 0..31, correctly rounded to ``precision`` (as Python floats)."""
    getcontext().prec = _DIGITS
    values = [Decimal(2) ** (Decimal(j) / EXP_TABLE_SIZE) for j in range(EXP_TABLE_SIZE)]
    if precision.name == "single":
        return [float(np.float32(str(v))) for v in values]
    return [float(v) for v in values]


def _rounded(value: Decimal, precision: EmbeddedPrecision) -> float:
    return float(np.float32(str(value))) if precision.name == "single" else float(value)


def _split_ln2(precision: EmbeddedPrecision, fast_bound: float, mantissa_bits: int) -> tuple[float, float]:
    """ln2/32 = hi + lo with hi's low bits zero, so that k * hi is exact for |k| <= 32 fast_bound/ln2 + 1."""
    getcontext().prec = _DIGITS
    ln2_n = Decimal(2).ln() / EXP_TABLE_SIZE
    k_bits = math.ceil(math.log2(EXP_TABLE_SIZE * fast_bound / math.log(2) + 2))
    keep = mantissa_bits + 1 - k_bits
    exponent = math.floor(math.log2(float(ln2_n)))
    quantum = Fraction(2) ** (exponent - keep + 1)
    hi = Fraction(ln2_n) // quantum * quantum
    lo = Decimal(ln2_n) - Decimal(hi.numerator) / Decimal(hi.denominator)
    return float(hi), _rounded(lo, precision)


def fast_exp_source(precision: EmbeddedPrecision) -> str:
    """C text of ``smcimm_exp`` for ``precision`` (template ``smcimm_embedded_exp.c``)."""
    degree, fast_bound, uint, mantissa_bits = _SETTINGS[precision.name]
    c = precision.constant
    getcontext().prec = _DIGITS
    shift = 1.5 * 2.0 ** mantissa_bits
    shift_bits = (np.array(shift, np.float32 if precision.name == "single" else np.float64)
                  .view(np.uint32 if precision.name == "single" else np.uint64))
    width = 32 if precision.name == "single" else 64
    zero_bits = (int(shift_bits) & -int(shift_bits)).bit_length() - 1
    if zero_bits < 5 or zero_bits + mantissa_bits - 5 < width:
        raise ValueError("the shift constant's bits must leave k mod 32 and shift out of the exponent field")
    hi, lo = _split_ln2(precision, fast_bound, mantissa_bits)
    n_over_ln2 = _rounded(EXP_TABLE_SIZE / Decimal(2).ln(), precision)
    coefficients = [_rounded(Decimal(1) / math.factorial(n), precision) for n in range(2, degree + 1)]
    poly = c(coefficients[-1])
    for coefficient in reversed(coefficients[:-1]):
        poly = f"{c(coefficient)} + r * ({poly})" if "+" in poly else f"{c(coefficient)} + r * {poly}"
    r_max = math.log(2) / (2 * EXP_TABLE_SIZE)
    truncation = f"{r_max ** (degree + 1) / math.factorial(degree + 1):.0e}"
    dtype, udtype = (np.float32, np.uint32) if precision.name == "single" else (np.float64, np.uint64)
    digits = 8 if precision.name == "single" else 16
    table = [f"0x{int(np.array(v, dtype).view(udtype)):0{digits}x}u" for v in exp_table(precision)]
    rows = ",\n    ".join(", ".join(table[i:i + 4]) for i in range(0, EXP_TABLE_SIZE, 4))
    return render("smcimm_embedded_exp.c", real=precision.real, uint=uint, table=rows, degree=degree,
                  truncation=truncation, fast_bound=c(fast_bound),
                  libm="expf" if precision.name == "single" else "exp", shift_exponent=mantissa_bits,
                  n_over_ln2=c(n_over_ln2), shift=c(shift), zero_bits=zero_bits,
                  ln2_hi=c(hi), ln2_lo=c(lo), poly=poly, exponent_shift=mantissa_bits - 5,
                  max_ulp=MAX_ULP[precision.name], f=precision.suffix, zero_below=c(_ZERO_BELOW[precision.name]),
                  zero_exponent=1075 if precision.name == "double" else 150)
