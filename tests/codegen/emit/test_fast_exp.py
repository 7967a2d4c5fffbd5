"""The embedded API's exp (codegen.emit.fast_exp, template smcimm_embedded_exp.c) against the host's libm."""

from __future__ import annotations

import re

import numpy as np
import pytest

from codegen.emit.fast_exp import EXP_SETTINGS, exp_table, fast_exp_source
from codegen.emit.precision import DOUBLE, SINGLE
from smcimm.sim.compiled.toolchain import compile_c

_DRIVER = r"""
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include "exp_double.h"
#include "exp_single.h"
/* argv: none. stdout: the max error of the double and the single exp where the result is normal, in
 * ulps of the result, over a grid of [normal bound, 0] (against libm's exp; single against the double
 * exp of the float argument, rounded once), then the same where it is subnormal, in units of the smallest
 * subnormal, over a grid of [clamp - 2, normal bound], then the special values exp(-0), exp(-745.3),
 * exp(-inf), isnan(exp(NaN)), expf(-104.5f), isnan(expf(NaN)), expf(-inf). */
#define GRID 2000000
int main(void) {
    double worst = 0.0, worst_f = 0.0, worst_sub = 0.0, worst_sub_f = 0.0;
    long i;
    for (i = 0; i <= GRID; ++i) {
        double x = %(double_normal)r * (double)i / GRID, ref = exp(x);
        float xf = (float)(%(single_normal)r * (double)i / GRID);
        double ref_f = exp((double)xf);
        int e;
        frexp(ref, &e);
        if (fabs(smcimm_exp(x) - ref) / ldexp(1.0, e - 53) > worst)
            worst = fabs(smcimm_exp(x) - ref) / ldexp(1.0, e - 53);
        frexp(ref_f, &e);
        if (ref_f >= 0x1p-126 && fabs((double)smcimm_expf(xf) - ref_f) / ldexp(1.0, e - 24) > worst_f)
            worst_f = fabs((double)smcimm_expf(xf) - ref_f) / ldexp(1.0, e - 24);
    }
    for (i = 0; i <= GRID; ++i) {
        double x = %(double_normal)r + (%(double_clamp)r - 2.0 - %(double_normal)r) * (double)i / GRID;
        double xs = %(single_normal)r + (%(single_clamp)r - 2.0 - %(single_normal)r) * (double)i / GRID;
        float xf = (float)xs;
        /* x86-64 long double: 64-bit significand and a wider exponent, so expl is normal here */
        long double ref = expl((long double)x);
        double ref_f = exp((double)xf);
        if (ref < 0x1p-1022L && fabsl((long double)smcimm_exp(x) - ref) / 0x1p-1074L > worst_sub)
            worst_sub = (double)(fabsl((long double)smcimm_exp(x) - ref) / 0x1p-1074L);
        if (ref_f < 0x1p-126 && fabs((double)smcimm_expf(xf) - ref_f) / 0x1p-149 > worst_sub_f)
            worst_sub_f = fabs((double)smcimm_expf(xf) - ref_f) / 0x1p-149;
    }
    printf("%%.6f %%.6f %%.6f %%.6f %%.17g %%.17g %%.17g %%d %%.9g %%d %%.9g\n", worst, worst_f, worst_sub,
           worst_sub_f, smcimm_exp(-0.0), smcimm_exp(-745.3), smcimm_exp(-INFINITY),
           isnan(smcimm_exp(NAN)) != 0, (double)smcimm_expf(-104.5f), isnan(smcimm_expf(NAN)) != 0,
           (double)smcimm_expf(-INFINITY));
    return 0;
}
"""


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    import subprocess

    tmp = tmp_path_factory.mktemp("exp")
    (tmp / "exp_double.h").write_text(
        "#define casadi_real double\n#define SMCIMM_INLINE\n" + fast_exp_source(DOUBLE)
    )
    (tmp / "exp_single.h").write_text(fast_exp_source(SINGLE).replace("smcimm_exp", "smcimm_expf"))
    (tmp / "driver.c").write_text(
        _DRIVER
        % {
            "double_normal": EXP_SETTINGS["double"].normal_bound,
            "single_normal": EXP_SETTINGS["single"].normal_bound,
            "double_clamp": EXP_SETTINGS["double"].zero_below,
            "single_clamp": EXP_SETTINGS["single"].zero_below,
        }
    )
    exe = compile_c(
        [tmp / "driver.c"], tmp / "driver", flags=("-std=c99", "-ffp-contract=off"), include_dirs=[tmp]
    )
    return subprocess.run([str(exe)], capture_output=True, text=True, check=True, timeout=120).stdout.split()


def test_exp_is_within_its_documented_ulp_error_where_the_result_is_normal(measured):
    """Double within max_ulp of libm's exp (itself within about 0.5 ulp of exp), single within max_ulp of
    the exact exp of the float argument, on 2e6 points of [ln of the smallest normal, 0]."""
    assert 0.0 < float(measured[0]) <= EXP_SETTINGS["double"].max_ulp
    assert 0.0 < float(measured[1]) <= EXP_SETTINGS["single"].max_ulp


def test_exp_is_within_its_documented_error_where_the_result_is_subnormal(measured):
    """Below the normal range down to 2 past the clamp (2e6 points): within max_subnormal_ulp of the
    smallest subnormal (the result is rounded once to that grid, from a value within about an ulp of
    the precision: at most 0.5 + a fraction of the grid's unit)."""
    assert 0.0 < float(measured[2]) <= EXP_SETTINGS["double"].max_subnormal_ulp
    assert 0.0 < float(measured[3]) <= EXP_SETTINGS["single"].max_subnormal_ulp


def test_exp_special_values_are_the_correctly_rounded_ones(measured):
    """exp(-0) = 1, 0 below half the smallest subnormal and at -inf, NaN for NaN, in both precisions."""
    assert float(measured[4]) == 1.0 and float(measured[5]) == 0.0 and float(measured[6]) == 0.0
    assert measured[7] == "1" and float(measured[8]) == 0.0 and measured[9] == "1"
    assert float(measured[10]) == 0.0


@pytest.mark.parametrize("precision", [DOUBLE, SINGLE], ids=["double", "single"])
def test_exp_has_no_branch_and_no_library_call(precision):
    """The function's body (outside the SMCIMM_LIBM_EXP branch) has one return, no if, no loop, no call
    but the table read: the same instructions for every argument (the clamp is a select)."""
    text = fast_exp_source(precision)
    body = text[text.index("static " + precision.real + " smcimm_exp(") :]
    body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
    assert body.count("return") == 1
    assert not re.search(r"\b(if|for|while|goto|switch)\b", body)
    assert not re.search(r"\b(expf?|ldexpf?|scalbnf?)\s*\(", body)


@pytest.mark.parametrize("precision", [DOUBLE, SINGLE], ids=["double", "single"])
def test_exp_table_is_the_correctly_rounded_powers_of_two(precision):
    """2^(j/N) 2^S rounded once: squaring the table's entries j and 2j agree to an ulp of the precision."""
    settings = EXP_SETTINGS[precision.name]
    table = np.array(exp_table(precision)) * 2.0**-settings.scale
    half = settings.table_size // 2
    eps = np.finfo(np.float32 if precision is SINGLE else np.float64).eps
    assert len(table) == 2 * half
    assert table[0] == 1.0 and table[half] == np.float64(np.sqrt(2.0)).astype(
        table.dtype if precision is DOUBLE else np.float32
    )
    assert np.all(np.abs(table[:half] ** 2 - table[::2]) <= 3 * eps * table[::2])
