"""The firmware's fuzz harness and its contract, in the quick suite: every kept input (an input that once
broke the contract, tests/codegen/emit/fuzz/corpus) replayed through the harness, and a property test of
the re-initialisation rule over the compiled library (corrupted field -> out.filter_reset at the next
step, the outputs finite and bounded at every step, no second reset after it). The long libFuzzer run is
``python -m tests.codegen.emit.fuzz_run`` (docs/fuzzing.md)."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smcimm.sim.compiled.toolchain import compile_c
from tests.codegen.emit.fuzz_run import CORPUS, GENERATED, HARNESS, HERE, PRECISIONS

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)
#: The default tuning's u_max [rad/s] (model/eha/scenarios/paper.toml).
U_MAX = 1000.0
#: Steps logged after the corruption.
AFTER = 4
FIELDS = ("mu", "x", "P", "y_hold", "u_prev", "current", "started")
#: The health check's tolerance on the sum of mu (the firmware's SMCIMM_MU_TOLERANCE).
MU_TOLERANCE = {"double": 1e-9, "single": 1e-6}

_REPLAY_MAIN = r"""
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);
/* Each file named on the command line once through the harness (libFuzzer's replay, without it). */
int main(int argc, char **argv) {
    int i;
    for (i = 1; i < argc; ++i) {
        static uint8_t data[1 << 16];
        size_t n;
        FILE *f = fopen(argv[i], "rb");
        if (!f) return 2;
        n = fread(data, 1, sizeof data, f);
        fclose(f);
        LLVMFuzzerTestOneInput(data, n);
    }
    return 0;
}
"""


@pytest.mark.parametrize("precision", sorted(PRECISIONS))
def test_kept_fuzz_inputs_replay_within_the_contract(precision, tmp_path):
    inputs = sorted((CORPUS / precision).glob("*"))
    if precision == "double":
        assert inputs, "the inputs that found bugs are kept in tests/codegen/emit/fuzz/corpus"
    main = tmp_path / "replay_main.c"
    main.write_text(_REPLAY_MAIN)
    source, macros = PRECISIONS[precision]
    exe = compile_c(
        [HARNESS, GENERATED / source, main],
        tmp_path / "replay",
        flags=("-std=c99", "-O1", "-ffp-contract=off", *macros),
        include_dirs=[GENERATED],
    )
    # both corpora through each build: an input is a byte program, valid for either precision
    every = sorted(CORPUS.glob("*/*"))
    done = subprocess.run([str(exe), *map(str, every)], capture_output=True, timeout=120, check=False)
    assert done.returncode == 0, f"a kept input breaks the {precision} contract (exit {done.returncode})"


@pytest.fixture(scope="module", params=sorted(PRECISIONS))
def library(request, tmp_path_factory):
    source, macros = PRECISIONS[request.param]
    lib = compile_c(
        [HERE / "corrupt_run.c", GENERATED / source],
        tmp_path_factory.mktemp(request.param) / "libcorrupt.so",
        shared=True,
        flags=("-std=c99", *macros),
        include_dirs=[GENERATED],
    )
    handle = ctypes.CDLL(str(lib))
    handle.corrupt_run.restype = ctypes.c_int
    handle.corrupt_run.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_int]
    handle.corrupt_run.argtypes += [ctypes.POINTER(ctypes.c_double)]
    return request.param, handle


def _must_reset(precision: str, field: str, index: int, value: float, before: int) -> bool:
    """Whether the header's rule requires a reset at the first step after the corruption (a
    conservative reading: the cases where the value alone breaks a rule, whatever the old one was)."""
    if precision == "single":
        with np.errstate(over="ignore"):
            value = float(np.float32(value))  # as the C conversion rounds it (beyond FLT_MAX: inf)
    finite = math.isfinite(value)
    stored = value
    if field == "mu":
        return not finite or not (-0.0 <= stored <= 1.0 + MU_TOLERANCE[precision])
    if field in ("x", "y_hold"):
        return not finite
    if field == "u_prev":
        return not finite and before >= 1
    if field == "P":
        row, column = divmod((index & 0xFFFFFFFF) % 27 % 9, 3)  # as the C helper reduces it
        if row == column:
            return not finite or stored < 0.0
        return row < column and not finite and before >= 1  # the upper triangle, read by an update step
    return index not in (0, 1)  # current, started: either value reads a valid state


REALS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 5.0, -1e-300, 1e300, -1e300, 5e-324, 1e38, 1e-6, -1e-6]),
)


@settings(max_examples=300, deadline=None)
@given(
    field=st.sampled_from(FIELDS),
    index=st.one_of(st.integers(0, 40), st.sampled_from([-1, 2, 3, 255, 1 << 30, -(1 << 31), (1 << 31) - 1])),
    value=REALS,
    before=st.integers(0, 6),
)
def test_corrupted_state_is_reset_at_the_next_step_and_the_outputs_stay_bounded(
    library, field, index, value, before
):
    precision, handle = library
    log = (ctypes.c_double * (6 * AFTER))()
    assert handle.corrupt_run(before, FIELDS.index(field), index, value, AFTER, log) == 0
    steps = np.array(log).reshape(AFTER, 6)
    status, reset, u, xhat = steps[:, 0], steps[:, 1].astype(int), steps[:, 2], steps[:, 3:]
    assert set(status) <= {0.0, 3.0}  # SMCIMM_OK, SMCIMM_ESTATE
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= U_MAX)
    assert np.all(np.isfinite(xhat))
    if _must_reset(precision, field, index, value, before):
        assert reset[0] != 0, f"{field}[{index}] = {value!r} after {before} steps: no reset"
    if reset[0] != 0:
        # the re-initialised state is a fresh one: no second reset, the default tuning is intact
        assert np.all(reset[1:] == 0) and np.all(status == 0.0)
