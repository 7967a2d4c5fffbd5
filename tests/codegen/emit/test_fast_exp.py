"""The embedded API's exp (codegen.emit.fast_exp, template smcimm_embedded_exp.c) against the host's libm."""

from __future__ import annotations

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
/* argv: none. stdout: max ulp error of the double and single exp over a grid of [-bound, 0] (against
 * libm's exp; single against the double exp of the float argument, rounded once), then the special
 * values exp(-0), exp(-745.3), exp(-inf), isnan(exp(NaN)), expf(-104.5f), isnan(expf(NaN)). */
#define GRID 200000
int main(void) {
    double worst = 0.0, worst_f = 0.0;
    long i;
    for (i = 0; i <= GRID; ++i) {
        double x = -%(double_bound)r * (double)i / GRID, ref = exp(x);
        float xf = (float)(-%(single_bound)r * (double)i / GRID);
        double ref_f = exp((double)xf);
        int e;
        frexp(ref, &e);
        if (fabs(smcimm_exp(x) - ref) / ldexp(1.0, e - 53) > worst)
            worst = fabs(smcimm_exp(x) - ref) / ldexp(1.0, e - 53);
        frexp(ref_f, &e);
        if (fabs((double)smcimm_expf(xf) - ref_f) / ldexp(1.0, e - 24) > worst_f)
            worst_f = fabs((double)smcimm_expf(xf) - ref_f) / ldexp(1.0, e - 24);
    }
    printf("%%.6f %%.6f %%.17g %%.17g %%.17g %%d %%.9g %%d\n", worst, worst_f, smcimm_exp(-0.0),
           smcimm_exp(-745.3), smcimm_exp(-INFINITY), isnan(smcimm_exp(NAN)) != 0,
           (double)smcimm_expf(-104.5f), isnan(smcimm_expf(NAN)) != 0);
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
            "double_bound": EXP_SETTINGS["double"].fast_bound,
            "single_bound": EXP_SETTINGS["single"].fast_bound,
        }
    )
    exe = compile_c(
        [tmp / "driver.c"], tmp / "driver", flags=("-std=c99", "-ffp-contract=off"), include_dirs=[tmp]
    )
    return subprocess.run([str(exe)], capture_output=True, text=True, check=True, timeout=60).stdout.split()


def test_exp_is_within_its_documented_ulp_error_over_the_fast_range(measured):
    """Double within max_ulp of libm's exp (itself within about 0.5 ulp of exp), single within max_ulp of
    the exact exp of the float argument, on 2e5 points of [-bound, 0]."""
    assert 0.0 < float(measured[0]) <= EXP_SETTINGS["double"].max_ulp
    assert 0.0 < float(measured[1]) <= EXP_SETTINGS["single"].max_ulp


def test_exp_special_values_are_the_libraries(measured):
    """exp(-0) = 1, 0 below half the smallest subnormal and at -inf, NaN for NaN, in both precisions."""
    assert float(measured[2]) == 1.0 and float(measured[3]) == 0.0 and float(measured[4]) == 0.0
    assert measured[5] == "1" and float(measured[6]) == 0.0 and measured[7] == "1"


@pytest.mark.parametrize("precision", [DOUBLE, SINGLE], ids=["double", "single"])
def test_exp_table_is_the_correctly_rounded_powers_of_two(precision):
    """2^(j/N) rounded once: squaring the table's entries j and 2j agree to an ulp of the precision."""
    table = np.array(exp_table(precision))
    half = EXP_SETTINGS[precision.name].table_size // 2
    eps = np.finfo(np.float32 if precision is SINGLE else np.float64).eps
    assert len(table) == 2 * half
    assert table[0] == 1.0 and table[half] == np.float64(np.sqrt(2.0)).astype(
        table.dtype if precision is DOUBLE else np.float32
    )
    assert np.all(np.abs(table[:half] ** 2 - table[::2]) <= 3 * eps * table[::2])
