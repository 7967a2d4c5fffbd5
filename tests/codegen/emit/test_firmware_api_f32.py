"""The single-precision embedded API (generated/smcimm_embedded_f32.c): strict float-only compile on the
host and for Cortex-M4F (no double helper), and a closed loop beside the double API.

Tolerances of the closed-loop comparison, with their reason: the law (2.5)-(2.6) divides quantities of
order C F y ~ 200 by C G = 0.0137, so one float rounding (6e-8 relative) there is ~1e-3 rad/s of u;
a few such roundings, and the slightly different plant trajectories the two loops then follow, stay
within U_TOLERANCE = 2e-2 rad/s (2e-5 of u_max; measured about 4e-3). The mode probabilities go through
exp and a normalisation in float: MU_TOLERANCE = 2e-3 (measured about 1e-4). Their sum is 1 within
the rounding of a float normalisation of r = 3 terms: MU_SUM_TOLERANCE = 8 FLT_EPSILON.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from codegen.emit.cflags import SINGLE_WARNINGS
from codegen.emit.precision import SINGLE
from smcimm.io.matrices import DEFAULT_MATRICES_FILE
from smcimm.sim.compiled.toolchain import STRICT_FLAGS, compile_c
from tests.conftest import mode_names

GENERATED = DEFAULT_MATRICES_FILE.parent
pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)
ARM_GCC = shutil.which("arm-none-eabi-gcc")
U_TOLERANCE = 2e-2
MU_TOLERANCE = 2e-3
MU_SUM_TOLERANCE = 8 * float(np.finfo(np.float32).eps)
STEPS, FAULT_STEP, NAN_STEP = 4000, 2000, 1000

_DRIVER = r"""#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "eha_matrices.h"
#include "smcimm_embedded.h"
#include "smcimm_embedded_f32.h"

#define STEPS 4000
#define FAULT_STEP 2000
#define NAN_STEP 1000

static void desired(int k, double xd[3]) {
    const double w = 2.0 * 3.14159265358979323846 * 2.0, t = k * EHA_SAMPLE_TIME;
    xd[0] = 0.07 + 0.005 * sin(w * t);
    xd[1] = 0.005 * w * cos(w * t);
    xd[2] = -0.005 * w * w * sin(w * t);
}

static void plant(int mode, double x[3], double u) {
    double next[3];
    int a;
    for (a = 0; a < 3; ++a)
        next[a] = EHA_F[mode][a][0] * x[0] + EHA_F[mode][a][1] * x[1] + EHA_F[mode][a][2] * x[2]
                  + EHA_G[mode][a] * u;
    for (a = 0; a < 3; ++a) x[a] = next[a];
}

/* 1 if every estimate, covariance and probability of the state is finite. */
static int finite_f32(const smcimm_f32_imm_state *s) {
    const float *v = &s->bank[s->current].x[0][0];
    int i;
    for (i = 0; i < 3 * SMCIMM_N_MODES; ++i) if (!(fabsf(v[i]) <= 3.4e38f)) return 0;
    for (v = &s->bank[s->current].P[0][0][0], i = 0; i < 9 * SMCIMM_N_MODES; ++i)
        if (!(fabsf(v[i]) <= 3.4e38f)) return 0;
    for (i = 0; i < SMCIMM_N_MODES; ++i) if (!(fabsf(s->bank[s->current].mu[i]) <= 3.4e38f)) return 0;
    return 1;
}

static int finite_double(const smcimm_imm_state *s) {
    const double *v = &s->bank[s->current].x[0][0];
    int i;
    for (i = 0; i < 3 * SMCIMM_N_MODES; ++i) if (!(fabs(v[i]) <= 1.7e308)) return 0;
    for (v = &s->bank[s->current].P[0][0][0], i = 0; i < 9 * SMCIMM_N_MODES; ++i)
        if (!(fabs(v[i]) <= 1.7e308)) return 0;
    for (i = 0; i < SMCIMM_N_MODES; ++i) if (!(fabs(s->bank[s->current].mu[i]) <= 1.7e308)) return 0;
    return 1;
}

/* argv: glitch value, first step, number of steps, component mask (bit a: component a); none if 0. */
int main(int argc, char **argv) {
    double glitch = argc > 1 ? atof(argv[1]) : 0.0;
    int glitch_step = argc > 2 ? atoi(argv[2]) : 3000, glitch_len = argc > 3 ? atoi(argv[3]) : 1;
    int glitch_mask = argc > 4 ? atoi(argv[4]) : 7;
    smcimm_tuning td; smcimm_imm_state sd; smcimm_output od;
    smcimm_f32_tuning tf; smcimm_f32_imm_state sf; smcimm_f32_output of;
    double xd_[3], xdn[3], x_d[3] = {0.0702, 0.0, 0.0}, x_f[3] = {0.0702, 0.0, 0.0}, z[3];
    double P0[9] = {1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6}, mu0[SMCIMM_N_MODES] = {1.0};
    float P0f[9], mu0f[SMCIMM_N_MODES] = {1.0f}, xf0[3], zf[3], xdf[3], xdnf[3];
    unsigned long seed = 12345;
    int k, a, i, mode;
    for (a = 0; a < 9; ++a) P0f[a] = (float)P0[a];
    smcimm_default_tuning(&td); smcimm_f32_default_tuning(&tf);
    desired(0, xd_);
    for (a = 0; a < 3; ++a) xf0[a] = (float)xd_[a];
    if (smcimm_imm_init(&sd, &td, xd_, P0, mu0) || smcimm_f32_imm_init(&sf, &tf, xf0, P0f, mu0f)) return 1;
    for (k = 0; k < STEPS; ++k) {
        double noise[3];
        mode = k < FAULT_STEP || SMCIMM_N_MODES == 1 ? 0 : 1; /* one mode: no fault to switch to */
        desired(k, xd_); desired(k + 1, xdn);
        for (a = 0; a < 3; ++a) {
            seed = seed * 6364136223846793005UL + 1442695040888963407UL;
            noise[a] = ((double)(seed >> 11) / 9007199254740992.0 - 0.5) * 2e-5;
        }
        for (a = 0; a < 3; ++a) z[a] = x_d[a] + noise[a];
        if (k == NAN_STEP) z[1] = NAN;
        if (k >= glitch_step && k < glitch_step + glitch_len && glitch != 0.0)
            for (a = 0; a < 3; ++a) if (glitch_mask & (1 << a)) z[a] = glitch;
        if (smcimm_imm_step(&sd, z, xd_, xdn, &od)) return 2;
        for (a = 0; a < 3; ++a) {
            zf[a] = (float)(x_f[a] + noise[a]); xdf[a] = (float)xd_[a]; xdnf[a] = (float)xdn[a];
        }
        if (k == NAN_STEP) zf[1] = NAN;
        if (k >= glitch_step && k < glitch_step + glitch_len && glitch != 0.0)
            for (a = 0; a < 3; ++a) if (glitch_mask & (1 << a)) zf[a] = (float)glitch;
        if (smcimm_f32_imm_step(&sf, zf, xdf, xdnf, &of)) return 3;
        printf("%d %.17g %.9g %d %d", k, od.u, (double)of.u, od.measurement_skipped, of.measurement_skipped);
        for (i = 0; i < SMCIMM_N_MODES; ++i) printf(" %.17g", od.mu[i]);
        for (i = 0; i < SMCIMM_N_MODES; ++i) printf(" %.9g", (double)of.mu[i]);
        printf(" %d %d\n", finite_f32(&sf), finite_double(&sd));
        plant(mode, x_d, od.u);
        plant(mode, x_f, (double)of.u);
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def driver(tmp_path_factory) -> Path:
    """The closed-loop driver, linking the double and the single API (from generated/, which
    tests/codegen/emit/test_firmware_api.py checks is current)."""
    directory = tmp_path_factory.mktemp("f32")
    (directory / "driver.c").write_text(_DRIVER)
    return compile_c(
        [directory / "driver.c", GENERATED / "smcimm_embedded.c", GENERATED / "smcimm_embedded_f32.c"],
        directory / "driver",
        flags=STRICT_FLAGS,
        include_dirs=[GENERATED],
    )


def _run(driver: Path, *args: object) -> dict[str, np.ndarray]:
    result = subprocess.run(
        [str(driver), *map(str, args)], capture_output=True, text=True, check=True, timeout=120
    )
    d = np.loadtxt(result.stdout.splitlines())
    r = len(mode_names())  # the driver prints SMCIMM_N_MODES probabilities per API
    return {
        "u": d[:, 1],
        "u_f32": d[:, 2],
        "skipped": d[:, 3],
        "skipped_f32": d[:, 4],
        "mu": d[:, 5 : 5 + r],
        "mu_f32": d[:, 5 + r : 5 + 2 * r],
        "finite_f32": d[:, 5 + 2 * r],
        "finite": d[:, 6 + 2 * r],
    }


def test_host_compile_is_float_only_and_warning_free(tmp_path):
    compile_c(
        [GENERATED / "smcimm_embedded_f32.c"],
        tmp_path / "f32.o",
        flags=["-std=c99", *SINGLE_WARNINGS, "-O2", "-c"],
    )


def test_closed_loop_beside_the_double_api(driver):
    """4000 steps of a sinusoidal reference with deterministic measurement noise, the plant switching
    from mode 0 to mode 1 at step 2000 and a NaN velocity at step 1000: no NaN anywhere, mu a
    distribution, u and mu within the documented tolerances of the double API's."""
    run = _run(driver)
    assert len(run["u"]) == STEPS
    for name, values in run.items():
        assert np.isfinite(values).all(), name
    assert run["finite_f32"].all() and run["finite"].all()
    assert run["skipped"][NAN_STEP] == run["skipped_f32"][NAN_STEP] == 1
    assert run["skipped_f32"].sum() == 1
    mu = run["mu_f32"]
    assert (mu >= 0).all() and np.abs(mu.sum(axis=1) - 1).max() <= MU_SUM_TOLERANCE
    assert np.abs(run["u_f32"] - run["u"]).max() <= U_TOLERANCE
    assert np.abs(mu - run["mu"]).max() <= MU_TOLERANCE
    fault = min(1, len(mode_names()) - 1)
    assert mu[-1].argmax() == run["mu"][-1].argmax() == fault  # both detect the fault
    assert np.abs(run["u"]).max() > 100  # the comparison is not trivial


@pytest.mark.parametrize("mask", [1, 2, 4, 7])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_glitch_at_the_largest_z_limit_leaves_the_float_filters_finite(driver, mask, sign):
    """One measurement at +-SMCIMM_MAX_Z_LIMIT (the default z_limit of the single API, so accepted) in
    some components: the float filters stay finite, and so does everything else."""
    run = _run(driver, sign * SINGLE.max_z_limit, 3000, 1, mask)
    assert run["skipped_f32"][3000] == 0
    assert run["finite_f32"].all()
    for name, values in run.items():
        assert np.isfinite(values).all(), name


def test_a_glitch_beyond_the_largest_z_limit_is_held(driver):
    run = _run(driver, 2 * SINGLE.max_z_limit, 3000, 1, 7)
    assert run["skipped_f32"][3000] == 1 and run["skipped"][3000] == 0  # the double API's z_limit is 1e6
    assert run["finite_f32"].all() and np.isfinite(run["u_f32"]).all()


_VALIDATION = r"""
#include <math.h>
#include "smcimm_embedded_f32.h"
int main(void) {
    smcimm_f32_tuning t;
    smcimm_f32_imm_state s;
    float x0[3] = {0.07f, 0.0f, 0.0f}, P0[9] = {1e-6f, 0, 0, 0, 1e-6f, 0, 0, 0, 1e-6f},
          mu0[SMCIMM_N_MODES] = {1.0f};
    int i, fails = 0;
    smcimm_f32_default_tuning(&t);
    if (smcimm_f32_imm_init(&s, &t, x0, P0, mu0) != SMCIMM_OK) return 1;
    if (!(t.z_limit == SINGLE_MAX_Z_LIMIT)) return 2;
    t.z_limit = SINGLE_MAX_Z_LIMIT + 1.0f; fails += smcimm_f32_imm_init(&s, &t, x0, P0, mu0) == SMCIMM_EINVAL;
    smcimm_f32_default_tuning(&t);
    for (i = 0; i < 3; ++i) t.R[i][i] = 1e-11f;                      /* det R = 1e-33 < 1e-30 */
    fails += smcimm_f32_imm_init(&s, &t, x0, P0, mu0) == SMCIMM_EINVAL;
    for (i = 0; i < 3; ++i) t.R[i][i] = 1e-10f;                      /* det R = 1e-30: accepted */
    fails += smcimm_f32_imm_init(&s, &t, x0, P0, mu0) == SMCIMM_OK;
    smcimm_f32_default_tuning(&t);
    t.transition[0][0] += 1e-5f;                                     /* row sum 1 + 1e-5 */
    fails += smcimm_f32_imm_init(&s, &t, x0, P0, mu0) == SMCIMM_EINVAL;
    t.transition[0][0] -= 1e-5f; t.transition[0][SMCIMM_N_MODES > 1] += 2e-7f; /* within float rounding */
    fails += smcimm_f32_imm_init(&s, &t, x0, P0, mu0) == SMCIMM_OK;
    smcimm_f32_default_tuning(&t);
    t.Q[1][1] = INFINITY;                                            /* FLT_MAX test rejects inf */
    fails += smcimm_f32_imm_init(&s, &t, x0, P0, mu0) == SMCIMM_EINVAL;
    t.Q[1][1] = 3.4e38f;
    fails += smcimm_f32_imm_init(&s, &t, x0, P0, mu0) == SMCIMM_OK;
    return fails == 7 ? 0 : 10 + fails;
}
"""


def test_init_validates_the_single_precision_bounds(tmp_path):
    (tmp_path / "v.c").write_text(_VALIDATION.replace("SINGLE_MAX_Z_LIMIT", f"{SINGLE.max_z_limit!r}f"))
    exe = compile_c(
        [tmp_path / "v.c", GENERATED / "smcimm_embedded_f32.c"],
        tmp_path / "v",
        flags=STRICT_FLAGS,
        include_dirs=[GENERATED],
    )
    assert subprocess.run([str(exe)], timeout=60).returncode == 0


_M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-O2")
_M7 = ("-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-O2")


@pytest.mark.skipif(ARM_GCC is None, reason="arm-none-eabi-gcc not installed (Debian: gcc-arm-none-eabi)")
def test_cortex_m4f_object_of_the_single_api_calls_no_double_helper(tmp_path):
    obj = tmp_path / "m4f.o"
    subprocess.run(
        [
            ARM_GCC,
            "-std=c99",
            *SINGLE_WARNINGS,
            *_M4F,
            "-c",
            str(GENERATED / "smcimm_embedded_f32.c"),
            "-o",
            str(obj),
        ],
        check=True,
        timeout=300,
    )
    symbols = subprocess.run(
        ["arm-none-eabi-nm", str(obj)], capture_output=True, text=True, check=True
    ).stdout
    undefined = {line.split()[-1] for line in symbols.splitlines() if line.split()[0] == "U"}
    assert not [s for s in undefined if s.startswith("__aeabi_d")], undefined
    assert undefined <= {"expf", "sqrtf", "fabsf"}, undefined  # fmaxf/fminf: compare and select


@pytest.mark.skipif(ARM_GCC is None, reason="arm-none-eabi-gcc not installed (Debian: gcc-arm-none-eabi)")
@pytest.mark.parametrize(
    "name, warnings, flags",
    [
        ("smcimm_embedded.c", "double", _M7),
        ("smcimm_embedded_f32.c", "single", _M7),
        ("smcimm_embedded.c", "double", _M4F),
    ],
)
def test_firmware_files_compile_strict_for_cortex_m(tmp_path, name, warnings, flags):
    from codegen.emit.cflags import EMBEDDED_WARNINGS

    chosen = SINGLE_WARNINGS if warnings == "single" else EMBEDDED_WARNINGS
    subprocess.run(
        [ARM_GCC, "-std=c99", *chosen, *flags, "-c", str(GENERATED / name), "-o", str(tmp_path / "x.o")],
        check=True,
        timeout=300,
    )


def test_a_stuck_velocity_sensor_keeps_u_finite_and_mu_a_distribution(driver):
    """The documented limit of binary32: a velocity measurement stuck at 100 m/s for 200 samples
    (within z_limit, contradicting every mode model) may leave the float filters' estimates NaN (the
    header says to re-initialise after such a fault; the double filters stay finite), but u stays
    finite and mu a distribution at every step."""
    run = _run(driver, 100.0, 3000, 200, 2)
    assert run["finite"].all()
    assert np.isfinite(run["u_f32"]).all()
    mu = run["mu_f32"]
    assert np.isfinite(mu).all() and (mu >= 0).all() and np.abs(mu.sum(axis=1) - 1).max() <= MU_SUM_TOLERANCE


@pytest.mark.skipif(ARM_GCC is None, reason="arm-none-eabi-gcc not installed (Debian: gcc-arm-none-eabi)")
@pytest.mark.parametrize("flags", [_M4F, _M7], ids=["cortex-m4f", "cortex-m7"])
def test_example_builds_for_cortex_m(tmp_path, flags):
    """The example compiles strict and links bare-metal with newlib (semihosting specs) for both targets."""
    from codegen.emit.cflags import EMBEDDED_WARNINGS

    subprocess.run(
        [
            ARM_GCC,
            "-std=c99",
            *EMBEDDED_WARNINGS,
            *flags,
            f"-I{GENERATED}",
            "-c",
            str(GENERATED / "example_main.c"),
            "-o",
            str(tmp_path / "example.o"),
        ],
        check=True,
        timeout=300,
    )
    subprocess.run(
        [
            ARM_GCC,
            "-std=c99",
            *flags,
            "--specs=rdimon.specs",
            f"-I{GENERATED}",
            str(GENERATED / "example_main.c"),
            str(GENERATED / "smcimm_embedded.c"),
            "-lm",
            "-o",
            str(tmp_path / "example.elf"),
        ],
        check=True,
        timeout=300,
    )
