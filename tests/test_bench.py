"""The benchmark runs end to end on a short horizon and writes bench.json in the agreed format."""

from __future__ import annotations

import json
import shutil

import pytest

from smcimm.bench import run_bench

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler")


def test_run_bench_writes_bench_json(tmp_path):
    result = run_bench(steps=300, out_dir=tmp_path, reference_steps=50, vm_steps=50, repeats=1)
    written = json.loads((tmp_path / "bench.json").read_text())
    assert set(written) == {"per_step_seconds", "instructions_per_step", "steps"}
    assert written["steps"] == 300
    assert set(written["per_step_seconds"]) == {"reference", "casadi_vm", "compiled_rollout", "plain_c"}
    assert all(v > 0 for v in written["per_step_seconds"].values())
    assert set(written["instructions_per_step"]) == {"smc_imm", "smc"}
    if shutil.which("valgrind"):
        counts = written["instructions_per_step"]
        assert 0 < counts["smc"] < counts["smc_imm"] < 20_000
    assert result["check"] == 0.0                       # compiled rollout == plain C loop, bit for bit
    assert "target: compiled >= 500x reference" in result["table"]
