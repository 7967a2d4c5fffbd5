"""The embedded C API and the example program: strict C99 compile, no heap/globals, output = Python."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from codegen import controller as ctl
from codegen import example
from codegen.ccompile import STRICT_FLAGS, compile_c
from smcimm.compiled import Tuning, default_model
from smcimm.matrices import DEFAULT_MATRICES_FILE, load_matrices

GENERATED = DEFAULT_MATRICES_FILE.parent
pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler")
C_FILES = ("smcimm_step.c", "smcimm_step.h", "smcimm_rollout.c", "smcimm_embedded.c", "smcimm_embedded.h",
           "example_main.c", "eha_matrices.h")


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> Path:
    """The generated C files, as the current generator produces them, in a scratch directory."""
    import json

    directory = tmp_path_factory.mktemp("c")
    document = json.loads(DEFAULT_MATRICES_FILE.read_text())
    for name, content in ctl.controller_outputs(document, document["source_hash"]).items():
        (directory / name).write_bytes(content)
    shutil.copy(GENERATED / "eha_matrices.h", directory)
    return directory


def test_in_place_check_rejects_an_output_written_before_its_input_is_read():
    import casadi as ca

    from codegen.cgen import check_in_place, in_place_pairs, step_functions

    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [2 * x[0], x[1] + x[0]], ["x"], ["early", "late"])   # emitted in this order
    check_in_place(f, (("late", "x"),))                        # every read of x precedes it
    with pytest.raises(RuntimeError, match="early is written before the last read of x"):
        check_in_place(f, (("early", "x"),))
    model = default_model()
    pairs = in_place_pairs(model.n_modes)
    for function in step_functions(model):                     # what the embedded API relies on
        check_in_place(function, pairs.get(function.name(), ()))
    assert {"smc_imm_step_valid", "smc_imm_first", "smc_step"} <= set(pairs)


def test_checked_in_files_are_current(sources):
    for name in C_FILES:
        assert (GENERATED / name).read_bytes() == (sources / name).read_bytes(), (
            f"generated/{name} is stale: run `python -m codegen`")


@pytest.mark.parametrize("name", ["smcimm_embedded.c", "example_main.c", "smcimm_rollout.c"])
def test_strict_c99_compile(sources, name, tmp_path):
    compile_c([sources / name], tmp_path / "x.o", flags=[*STRICT_FLAGS, "-c"], include_dirs=[sources])


def test_casadi_file_only_warns_about_unused_parameters(sources, tmp_path):
    """No CodeGenerator option removes the unused iw/w/mem parameters; nothing else is reported."""
    compile_c([sources / "smcimm_step.c"], tmp_path / "s.o", flags=[*STRICT_FLAGS, "-Wno-unused-parameter",
                                                                    "-c"])
    result = subprocess.run(["cc", *STRICT_FLAGS, "-Wno-error", "-c", str(sources / "smcimm_step.c"), "-o",
                             str(tmp_path / "s2.o")], capture_output=True, text=True)
    warnings = [line for line in result.stderr.splitlines() if "warning:" in line]
    assert warnings and all("[-Wunused-parameter]" in line for line in warnings)


def test_embedded_code_uses_only_math_h_and_no_mutable_globals(sources):
    for name in ("smcimm_embedded.c", "smcimm_embedded.h", "smcimm_step.c", "smcimm_step.h"):
        text = (sources / name).read_text()
        assert set(re.findall(r"#include\s*<([^>]+)>", text)) <= {"math.h"}, name
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), name
        for line in text.splitlines():
            if re.match(r"\s*static\b", line) and "(" not in line:
                assert re.match(r"\s*static\s+const\b", line), (name, line)
        assert "thread_local" not in text and "_Thread_local" not in text


def test_embedded_file_links_beside_the_casadi_file(sources, tmp_path):
    """The embedded TU keeps CasADi's entry points and helpers private (static or renamed), so a program
    may link both it and a separately compiled smcimm_step.c (no duplicate symbols) and call either."""
    driver = tmp_path / "both.c"
    driver.write_text('#include "smcimm_embedded.h"\n#include "smcimm_step.h"\n'
                      "int main(void) { smcimm_tuning t; smcimm_default_tuning(&t);\n"
                      "  return smc_step_n_in() == 5 && t.u_max > 0 ? 0 : 1; }\n")
    step_object = compile_c([sources / "smcimm_step.c"], tmp_path / "step.o",
                            flags=[*STRICT_FLAGS, "-Wno-unused-parameter", "-c"])
    exe = compile_c([driver, sources / "smcimm_embedded.c", step_object], tmp_path / "both",
                    flags=STRICT_FLAGS, include_dirs=[sources])
    assert subprocess.run([str(exe)], timeout=60).returncode == 0


def _run_example(sources: Path, tmp_path: Path) -> list[list[str]]:
    exe = compile_c([sources / "example_main.c", sources / "smcimm_embedded.c"], tmp_path / "example",
                    flags=STRICT_FLAGS, include_dirs=[sources])
    result = subprocess.run([str(exe)], capture_output=True, text=True, check=True, timeout=60)
    return [line.split() for line in result.stdout.splitlines() if not line.startswith("#")]


def _python_example() -> list[list[float]]:
    """The example's closed loop with the CasADi VM evaluating the same step Functions."""
    model, matrices = default_model(), load_matrices()
    T, F, G = matrices.sample_time, matrices.F, matrices.G
    smc, first, step = (ctl.smc_step_function(model), ctl.smc_imm_first_function(model),
                        ctl.smc_imm_step_function(model))
    tuning = Tuning().vector(model.n_modes)
    x = {"smc": list(example.INITIAL_STATE), "smc_imm": list(example.INITIAL_STATE)}
    xd0 = example.desired(0, T)
    hold = {"smc": np.array(xd0), "smc_imm": np.array(xd0)}
    mu, xs, Ps = np.eye(3)[0], np.tile(xd0, 3), np.tile((1e-6 * np.eye(3)).ravel(), 3)
    u_prev, rows = 0.0, []
    for k in range(example.STEPS):
        mode = 0 if k < example.FAULT_STEP else 1
        xd, xd_next = example.desired(k, T), example.desired(k + 1, T)
        for name in ("smc", "smc_imm"):
            z = np.array(x[name])
            if k == example.NAN_STEP:
                z[1] = np.nan
            if name == "smc":
                u, y = smc(z, xd, xd_next, hold[name], tuning)
                shown, skipped = np.eye(3)[0], int(not np.isfinite(z).all())
            elif k == 0:
                u, y, _ = first(z, xd, xd_next, mu, xs, hold[name], tuning)
                shown, skipped = mu, 0
            else:
                xs, Ps, mu, _, u, y, sk = step(z, xd, xd_next, mu, xs, Ps, u_prev, hold[name], tuning)
                shown, skipped = np.array(mu).ravel(), int(float(sk))
            u, hold[name] = float(u), np.array(y).ravel()
            rows.append([k, u, *x[name], *np.ravel(shown), skipped])
            x[name] = [F[mode][a][0] * x[name][0] + F[mode][a][1] * x[name][1] + F[mode][a][2] * x[name][2]
                       + G[mode][a] * u for a in range(3)]
            if name == "smc_imm":
                u_prev = u
    return rows


def test_example_program_matches_python(sources, tmp_path):
    printed = _run_example(sources, tmp_path)
    expected = _python_example()
    assert len(printed) == len(expected) == 2 * example.STEPS
    for line, row in zip(printed, expected):
        values = np.array([float(v) for v in line[2:]])
        assert int(line[0]) == row[0]
        assert np.allclose(values, row[1:], rtol=1e-12, atol=1e-300), (line, row)
    skipped = [int(line[-1]) for line in printed if int(line[0]) == example.NAN_STEP]
    assert skipped == [1, 1]


_VALIDATION_DRIVER = r"""
#include <math.h>
#include "smcimm_embedded.h"
int main(void) {
    smcimm_tuning t; smcimm_imm_state s; smcimm_output out;
    double x0[3] = {0.07, 0.0, 0.0}, P0[9] = {1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6}, mu0[SMCIMM_N_MODES] = {1.0};
    double bad_P0[9] = {1e-6, 1e-9, 0, 0, 1e-6, 0, 0, 0, 1e-6};
    smcimm_default_tuning(&t);
    if (smcimm_imm_init(&s, &t, x0, P0, mu0) != SMCIMM_OK) return 1;
    if (smcimm_imm_init(&s, &t, x0, bad_P0, mu0) != SMCIMM_EINVAL) return 2;
    if (smcimm_imm_step(&s, 0, x0, x0, &out) != SMCIMM_EINVAL) return 3;
    t.epsilon = 0.0;
    if (smcimm_imm_init(&s, &t, x0, P0, mu0) != SMCIMM_EINVAL) return 4;
    smcimm_default_tuning(&t);
    t.transition[0][0] = 0.5;
    if (smcimm_imm_init(&s, &t, x0, P0, mu0) != SMCIMM_EINVAL) return 5;
    smcimm_default_tuning(&t);
    t.u_max = NAN;
    if (smcimm_imm_init(&s, &t, x0, P0, mu0) != SMCIMM_EINVAL) return 6;
    return 0;
}
"""


def test_init_validates_settings(sources, tmp_path):
    driver = tmp_path / "validate.c"
    driver.write_text(_VALIDATION_DRIVER)
    exe = compile_c([driver, sources / "smcimm_embedded.c"], tmp_path / "validate", flags=STRICT_FLAGS,
                    include_dirs=[sources])
    assert subprocess.run([str(exe)], timeout=60).returncode == 0
