"""The embedded C API and the example program: strict C99 compile, no heap/globals, output = Python."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from codegen.design import controller_graph as ctl
from codegen.emit import example
from codegen.emit.cflags import EMBEDDED_WARNINGS, GCC_OPTIMISATION, SINGLE_WARNINGS
from codegen.emit.firmware_api import controller_outputs
from smcimm.io.matrices import DEFAULT_MATRICES_FILE, load_matrices
from smcimm.sim.compiled import Tuning
from smcimm.sim.compiled.toolchain import STRICT_FLAGS, compile_c
from tests.conftest import NO_CONTRACTION
from tests.controller_cases import default_constants

GENERATED = DEFAULT_MATRICES_FILE.parent
pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)
C_FILES = (
    "smcimm_step.c",
    "smcimm_step.h",
    "smcimm_rollout.c",
    "smcimm_embedded.c",
    "smcimm_embedded.h",
    "smcimm_embedded_f32.c",
    "smcimm_embedded_f32.h",
    "smcimm.mk",
    "smcimm.cmake",
    "example_main.c",
    "eha_matrices.h",
)
#: The firmware file sets and the warnings each passes on its own (codegen.emit.firmware_api.firmware_files).
FIRMWARE = {
    "double": (("smcimm_embedded.c", "smcimm_embedded.h"), EMBEDDED_WARNINGS),
    "single": (("smcimm_embedded_f32.c", "smcimm_embedded_f32.h"), SINGLE_WARNINGS),
}


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> Path:
    """The generated C files, as the current generator produces them, in a scratch directory."""
    import json

    directory = tmp_path_factory.mktemp("c")
    document = json.loads(DEFAULT_MATRICES_FILE.read_text())
    for name, content in controller_outputs(document, document["source_hash"]).items():
        (directory / name).write_bytes(content)
    shutil.copy(GENERATED / "eha_matrices.h", directory)
    return directory


def test_in_place_check_rejects_an_output_written_before_its_input_is_read():
    import casadi as ca

    from codegen.emit.casadi_c import check_in_place, in_place_pairs, step_functions

    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [2 * x[0], x[1] + x[0]], ["x"], ["early", "late"])  # emitted in this order
    check_in_place(f, (("late", "x"),))  # every read of x precedes it
    with pytest.raises(RuntimeError, match="early is written before the last read of x"):
        check_in_place(f, (("early", "x"),))
    model = default_constants()
    pairs = in_place_pairs()
    for function in step_functions(model):  # what the embedded API relies on
        check_in_place(function, pairs.get(function.name(), ()))
    assert set(pairs) == {"smc_imm_first", "smc_step"}  # the IMM cycles are banked


def test_checked_in_files_are_current(sources):
    for name in C_FILES:
        assert (GENERATED / name).read_bytes() == (sources / name).read_bytes(), (
            f"generated/{name} is stale: run `python -m codegen`"
        )


@pytest.mark.parametrize(
    "name", ["smcimm_embedded.c", "smcimm_embedded_f32.c", "example_main.c", "smcimm_rollout.c"]
)
def test_strict_c99_compile(sources, name, tmp_path):
    compile_c([sources / name], tmp_path / "x.o", flags=[*STRICT_FLAGS, "-c"], include_dirs=[sources])


@pytest.mark.parametrize("precision", sorted(FIRMWARE))
def test_firmware_files_compile_alone_strict_and_export_only_the_api(sources, tmp_path, precision):
    """The firmware set in a directory of its own (nothing else generated beside it), each file on its
    own, with -std=c99 and the warnings of its precision as errors, no pragma in it; the headers alone
    as C and (extern "C") as C++; the object defines no global symbol but the API's."""
    files, warnings = FIRMWARE[precision]
    for name in files:
        shutil.copy(sources / name, tmp_path)
        assert "#pragma" not in (tmp_path / name).read_text(), name
    source, header = files
    obj = compile_c([tmp_path / source], tmp_path / "api.o", flags=["-std=c99", *warnings, "-c"])
    compile_c([tmp_path / header], tmp_path / "h.o", flags=["-std=c99", *warnings, "-x", "c", "-c"])
    if shutil.which("c++"):
        assert 'extern "C"' in (tmp_path / header).read_text()
        subprocess.run(
            [
                "c++",
                "-std=c++11",
                "-Wall",
                "-Wextra",
                "-Werror",
                "-fsyntax-only",
                "-x",
                "c++",
                str(tmp_path / header),
            ],
            check=True,
            timeout=120,
        )
    names = subprocess.run(
        ["nm", "-g", "--defined-only", str(obj)], capture_output=True, text=True, check=True
    ).stdout.split()[2::3]
    api = "smcimm_f32_" if precision == "single" else "smcimm_"
    assert names and all(n.startswith(api) for n in names), names
    assert {
        f"{api}imm_step",
        f"{api}smc_step",
        f"{api}imm_init",
        f"{api}smc_init",
        f"{api}default_tuning",
    } == set(names)


def test_matrices_header_and_example_compile_alone_strict(sources, tmp_path):
    # The header in a file that includes it, as it is used: Clang reports an unused static inline
    # function of the main file, never one of an included header.
    (tmp_path / "m.c").write_text('#include "eha_matrices.h"\n')
    compile_c(
        [tmp_path / "m.c"],
        tmp_path / "m.o",
        flags=["-std=c99", *EMBEDDED_WARNINGS, "-c"],
        include_dirs=[sources],
    )
    compile_c(
        [sources / "example_main.c"],
        tmp_path / "e.o",
        flags=[*STRICT_FLAGS, "-Wmissing-prototypes", "-c"],
        include_dirs=[sources],
    )


def test_single_precision_file_has_no_double_constant_or_double_math(sources):
    text = (sources / "smcimm_embedded_f32.c").read_text()
    code = re.sub(r"/\*.*?\*/|//[^\n]*", "", text, flags=re.S)
    constants = re.findall(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)([fF]?)(?![\w.])", code)
    assert constants and all(suffix == "f" for _, suffix in constants), [c for c in constants if not c[1]]
    assert not re.search(r"(?<![\w])(fabs|sqrt|exp|fmin|fmax|pow|log)\(", code)
    assert "double" not in code


def test_makefile_fragment_builds_the_example_and_both_apis(sources, tmp_path):
    if shutil.which("make") is None:
        pytest.skip("no make")
    (tmp_path / "Makefile").write_text(
        f"include {sources}/smcimm.mk\n"
        "all: example f32.o\n"
        "example: $(SMCIMM_EXAMPLE) $(SMCIMM_SOURCES)\n"
        "\t$(CC) $(SMCIMM_CFLAGS) $^ -o $@ $(SMCIMM_LDLIBS)\n"
        "f32.o: $(SMCIMM_F32_SOURCES)\n"
        "\t$(CC) $(SMCIMM_F32_CFLAGS) -c $< -o $@\n"
    )
    subprocess.run(["make", "-s", "-C", str(tmp_path)], check=True, timeout=300, capture_output=True)
    result = subprocess.run(
        [str(tmp_path / "example")], capture_output=True, text=True, check=True, timeout=60
    )
    assert len(result.stdout.splitlines()) >= 2 * example.STEPS


@pytest.mark.slow  # a CMake configure and build
def test_cmake_fragment_builds_both_apis(sources, tmp_path):
    if shutil.which("cmake") is None:
        pytest.skip("no cmake")
    project = tmp_path / "project"
    project.mkdir()
    (project / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(smcimm_fragment C)\n"
        f'include("{sources}/smcimm.cmake")\n'
        "add_executable(example ${SMCIMM_EXAMPLE})\ntarget_link_libraries(example PRIVATE smcimm)\n"
        'add_executable(f32 "${CMAKE_CURRENT_SOURCE_DIR}/f32.c")\n'
        "target_link_libraries(f32 PRIVATE smcimm_f32)\n"
    )
    (project / "f32.c").write_text(
        '#include "smcimm_embedded_f32.h"\nint main(void) { smcimm_f32_tuning t; '
        "smcimm_f32_default_tuning(&t); return t.u_max > 0.0f ? 0 : 1; }\n"
    )
    build = tmp_path / "build"
    for command in (["cmake", "-S", str(project), "-B", str(build)], ["cmake", "--build", str(build)]):
        subprocess.run(command, check=True, timeout=600, capture_output=True)
    assert subprocess.run([str(build / "f32")], timeout=60).returncode == 0
    result = subprocess.run([str(build / "example")], capture_output=True, text=True, check=True, timeout=60)
    assert len(result.stdout.splitlines()) >= 2 * example.STEPS


def test_embedded_code_uses_only_math_h_and_no_mutable_globals(sources):
    """<math.h>, and <stdint.h> (a freestanding header: types only) for the exp's bit fields."""
    for name in (
        "smcimm_embedded.c",
        "smcimm_embedded.h",
        "smcimm_embedded_f32.c",
        "smcimm_embedded_f32.h",
        "smcimm_step.c",
        "smcimm_step.h",
    ):
        text = (sources / name).read_text()
        assert set(re.findall(r"#include\s*<([^>]+)>", text)) <= {"math.h", "stdint.h"}, name
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), name
        for line in text.splitlines():
            if re.match(r"\s*static\b", line) and "(" not in line:
                assert re.match(r"\s*static\s+const\b", line), (name, line)
        assert "thread_local" not in text and "_Thread_local" not in text


def test_embedded_file_links_beside_the_casadi_file(sources, tmp_path):
    """The embedded TU keeps CasADi's entry points and helpers private (static or renamed), so a program
    may link both it and a separately compiled smcimm_step.c (no duplicate symbols) and call either."""
    driver = tmp_path / "both.c"
    driver.write_text(
        '#include "smcimm_embedded.h"\n#include "smcimm_step.h"\n'
        "int main(void) { smcimm_tuning t; smcimm_default_tuning(&t);\n"
        "  return smc_step_n_in() == 5 && t.u_max > 0 ? 0 : 1; }\n"
    )
    step_object = compile_c([sources / "smcimm_step.c"], tmp_path / "step.o", flags=[*STRICT_FLAGS, "-c"])
    exe = compile_c(
        [driver, sources / "smcimm_embedded.c", step_object],
        tmp_path / "both",
        flags=STRICT_FLAGS,
        include_dirs=[sources],
    )
    assert subprocess.run([str(exe)], timeout=60).returncode == 0


def _run_example(sources: Path, tmp_path: Path) -> list[list[str]]:
    exe = compile_c(
        [sources / "example_main.c", sources / "smcimm_embedded.c"],
        tmp_path / "example",
        flags=STRICT_FLAGS,
        include_dirs=[sources],
    )
    result = subprocess.run([str(exe)], capture_output=True, text=True, check=True, timeout=60)
    return [line.split() for line in result.stdout.splitlines() if not line.startswith("#")]


def _python_example() -> list[list[float]]:
    """The example's closed loop with the CasADi VM evaluating the same step Functions."""
    model, matrices = default_constants(), load_matrices()
    T, F, G = matrices.sample_time, matrices.F, matrices.G
    smc, first, step = (
        ctl.smc_step_function(model),
        ctl.smc_imm_first_function(model),
        ctl.smc_imm_step_function(model),
    )
    tuning = Tuning().vector()
    x = {"smc": list(example.INITIAL_STATE), "smc_imm": list(example.INITIAL_STATE)}
    xd0 = example.desired(0, T)
    hold = {"smc": np.array(xd0), "smc_imm": np.array(xd0)}
    r = model.n_modes
    mu, xs, Ps = np.eye(r)[0], np.tile(xd0, r), np.tile((1e-6 * np.eye(3)).ravel(), r)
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
                shown, skipped = np.eye(r)[0], int(not np.isfinite(z).all())
            elif k == 0:
                u, y, _ = first(z, xd, xd_next, mu, xs, hold[name], tuning)
                shown, skipped = mu, 0
            else:
                xs, Ps, mu, _, u, y, sk = step(z, xd, xd_next, mu, xs, Ps, u_prev, hold[name], tuning)
                shown, skipped = np.array(mu).ravel(), int(float(sk))
            u, hold[name] = float(u), np.array(y).ravel()
            rows.append([k, u, *x[name], *np.ravel(shown), skipped])
            x[name] = [
                F[mode][a][0] * x[name][0]
                + F[mode][a][1] * x[name][1]
                + F[mode][a][2] * x[name][2]
                + G[mode][a] * u
                for a in range(3)
            ]
            if name == "smc_imm":
                u_prev = u
    return rows


def test_example_program_matches_python(sources, tmp_path):
    """The C example (strict flags) and the CasADi VM run the same closed loop: equal to 1e-12 relative
    to each printed column's scale (a column can pass through 0, e.g. the velocity or a mode's mu)."""
    if default_constants().n_modes < 2:
        pytest.skip("the example's plant switches to mode 1 at FAULT_STEP: it needs two modes")
    printed = _run_example(sources, tmp_path)
    expected = _python_example()
    assert len(printed) == len(expected) == 2 * example.STEPS
    assert [int(line[0]) for line in printed] == [row[0] for row in expected]
    got = np.array([[float(v) for v in line[2:]] for line in printed])
    want = np.array([row[1:] for row in expected], dtype=float)
    scale = np.abs(want).max(axis=0)
    assert (np.abs(got - want) <= 1e-12 * np.abs(want) + 1e-12 * scale).all(), np.abs(got - want).max(axis=0)
    skipped = [int(line[-1]) for line in printed if int(line[0]) == example.NAN_STEP]
    assert skipped == [1, 1]


_VALIDATION_DRIVER = r"""
#include <math.h>
#include "smcimm_embedded.h"
int main(void) {
    smcimm_tuning t; smcimm_imm_state s; smcimm_output out;
    double x0[3] = {0.07, 0.0, 0.0}, P0[9] = {1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6},
           mu0[SMCIMM_N_MODES] = {1.0};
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
    exe = compile_c(
        [driver, sources / "smcimm_embedded.c"],
        tmp_path / "validate",
        flags=STRICT_FLAGS,
        include_dirs=[sources],
    )
    assert subprocess.run([str(exe)], timeout=60).returncode == 0


_STEP_DRIVER = r"""
#include <stdio.h>
#include "smcimm_embedded.h"
/* stdin: cases of z[3] xd[3] xd_next[3] mu[r] x[3r] P[9r] u_prev y_hold[3] tuning[NT] (doubles);
 * stdout: u xhat[3] mu[r] skipped x[3r] P[9r] y_hold[3] after one smcimm_imm_step of a started state
 * (cases alternate the bank the state is read from). */
int main(void) {
    smcimm_imm_state s; smcimm_output out;
    double z[3], xd[3], xd_next[3], row[1 + 3 + SMCIMM_N_MODES + 1 + 12 * SMCIMM_N_MODES + 3];
    int i, n, c = 0;
    while (fread(z, sizeof(double), 3, stdin) == 3) {
        if (fread(xd, sizeof(double), 3, stdin) != 3 || fread(xd_next, sizeof(double), 3, stdin) != 3
            || fread(s.bank[c].mu, sizeof(double), SMCIMM_N_MODES, stdin) != SMCIMM_N_MODES
            || fread(s.bank[c].x, sizeof(double), 3 * SMCIMM_N_MODES, stdin) != 3 * SMCIMM_N_MODES
            || fread(s.bank[c].P, sizeof(double), 9 * SMCIMM_N_MODES, stdin) != 9 * SMCIMM_N_MODES
            || fread(&s.bank[c].u_prev, sizeof(double), 1, stdin) != 1
            || fread(s.bank[c].y_hold, sizeof(double), 3, stdin) != 3
            || fread(s.tuning, sizeof(double), SMCIMM_N_TUNING, stdin) != SMCIMM_N_TUNING) return 2;
        s.u_max_neg = -s.tuning[1]; /* the health check's copy of u_max (packed second) */
        s.current = c;
        c ^= 1;
        s.started = 1;
        if (smcimm_imm_step(&s, z, xd, xd_next, &out) != SMCIMM_OK) return 3;
        n = 0;
        row[n++] = out.u;
        for (i = 0; i < 3; ++i) row[n++] = out.xhat[i];
        for (i = 0; i < SMCIMM_N_MODES; ++i) row[n++] = out.mu[i];
        row[n++] = out.measurement_skipped;
        for (i = 0; i < 3 * SMCIMM_N_MODES; ++i) row[n++] = (&s.bank[s.current].x[0][0])[i];
        for (i = 0; i < 9 * SMCIMM_N_MODES; ++i) row[n++] = (&s.bank[s.current].P[0][0][0])[i];
        for (i = 0; i < 3; ++i) row[n++] = s.bank[s.current].y_hold[i];
        if (fwrite(row, sizeof(double), n, stdout) != (size_t)n) return 4;
    }
    return 0;
}
"""


@pytest.mark.parametrize("libm_exp", [True, False], ids=["libm-exp", "smcimm-exp"])
def test_embedded_step_is_bitwise_the_generated_step_for_every_measurement(sources, tmp_path, libm_exp):
    """The API's measurement test in C and its choice of specialised step: over random states, with
    valid measurements and with NaN, +-inf and finite-beyond-z_limit entries in each component, the
    embedded step's outputs and new state are the values of the spec step ``smc_imm_step`` (the same
    Function in CasADi's VM, which uses the same IEEE operations and libm) when built with
    SMCIMM_LIBM_EXP: bit for bit, up to the sign of a zero (the merged selections; no input here is -0).
    With the file's own exp (within 1 ulp of libm's), the likelihoods differ by at most
    about 2 ulp and the outputs, well-conditioned ratios and sums of them, by about 1e-15 relative:
    checked within 1e-12 (relative, and absolute for values near 0)."""
    from tests.controller_cases import IMM_INPUTS, columns, random_cases

    model = default_constants()
    cases = random_cases(40, model, seed=31)  # 200 cases, 40 of them non-finite
    limit = ctl.tuning_layout(model.n_modes)["z_limit"].start
    for k, case in enumerate(cases[::3]):
        case.z[k % 3] = (2.0 * case.tuning[limit], np.inf, -np.inf, np.nan)[k % 4]
    # Bitwise against the VM: exact where the C is the graph's IEEE operations in order, which
    # NO_CONTRACTION guarantees on any compiler (no fused multiply-add).
    exe = compile_c(
        [_write(tmp_path / "step.c", _STEP_DRIVER), sources / "smcimm_embedded.c"],
        tmp_path / "step",
        flags=(*STRICT_FLAGS, *NO_CONTRACTION, *(["-DSMCIMM_LIBM_EXP"] if libm_exp else [])),
        include_dirs=[sources],
    )
    stdin = np.concatenate([np.concatenate([np.ravel(getattr(c, n)) for n in IMM_INPUTS]) for c in cases])
    result = subprocess.run(
        [str(exe)], input=stdin.astype(float).tobytes(), capture_output=True, check=True, timeout=60
    )
    r = model.n_modes
    got = np.frombuffer(result.stdout, dtype=float).reshape(len(cases), -1)
    step = ctl.smc_imm_step_function(model)
    outputs = step.map(len(cases))(*columns(cases, IMM_INPUTS))
    expected = {name: np.array(value).T for name, value in zip(step.name_out(), outputs)}
    widths = {
        "u": 1,
        "xhat": 3,
        "mu_next": r,
        "measurement_skipped": 1,
        "xs_next": 3 * r,
        "Ps_next": 9 * r,
        "y_hold_next": 3,
    }
    start = 0
    for name, width in widths.items():
        if libm_exp:
            assert np.array_equal(got[:, start : start + width], expected[name], equal_nan=True), name
        else:
            assert np.allclose(
                got[:, start : start + width], expected[name], rtol=1e-12, atol=1e-12, equal_nan=True
            ), name
        start += width
    skipped = got[:, 4 + r]
    assert 60 <= skipped.sum() < len(cases)  # both branches taken


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_the_target_builds_use_the_gcc_flags_the_build_fragments_give():
    """The runtime's copy of the firmware's GCC flags (it does not import the generator) is the
    generator's, and smcimm.mk and smcimm.cmake name them."""
    from smcimm.targets.build import OPTIMISATION_FLAGS

    assert OPTIMISATION_FLAGS == GCC_OPTIMISATION
    assert f"SMCIMM_GCC_OPTFLAGS := {' '.join(GCC_OPTIMISATION)}\n" in (GENERATED / "smcimm.mk").read_text()
    assert (
        f"set(SMCIMM_GCC_OPTIONS {' '.join(GCC_OPTIMISATION)})\n" in (GENERATED / "smcimm.cmake").read_text()
    )
