"""The benchmark runs end to end on a short horizon and writes bench.json in the agreed format."""

from __future__ import annotations

import json
import platform
import shutil

import pytest

from smcimm.bench import run_bench

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler")


def test_run_bench_writes_bench_json(tmp_path):
    result = run_bench(steps=300, out_dir=tmp_path, reference_steps=50, vm_steps=50, repeats=1)
    written = json.loads((tmp_path / "bench.json").read_text())
    # The format, plus the x86-64-v3 counts and the compiler flags of each measurement.
    assert set(written) == {"per_step_seconds", "instructions_per_step", "instructions_per_step_x86_64_v3",
                            "steps", "compile_flags", "provenance"}
    assert written["provenance"]["precision"] == "double" and written["provenance"]["backend"] == "compiled"
    assert written["provenance"]["generated_source_hash"].startswith("sha256:")
    assert written["steps"] == 300
    assert set(written["per_step_seconds"]) == {"reference", "casadi_vm", "compiled_rollout", "plain_c",
                                                "plain_c_portable"}
    assert all(v > 0 for v in written["per_step_seconds"].values())
    assert set(written["instructions_per_step"]) == {"smc_imm", "smc_imm_held", "smc"}
    assert written["compile_flags"] == {"library_and_plain_c": ["-O2", "-march=native", "-mtune=generic"],
                                        "plain_c_portable": ["-O2"], "instructions": ["-O2"]}
    if shutil.which("valgrind"):
        counts = written["instructions_per_step"]
        assert 0 < counts["smc"] < counts["smc_imm"] < 20_000
        # a held measurement takes the prediction-only step: no update, no likelihoods
        assert counts["smc"] < counts["smc_imm_held"] < counts["smc_imm"]
        if platform.machine() == "x86_64":                # three-operand AVX code: fewer register copies
            v3 = written["instructions_per_step_x86_64_v3"]
            assert 0 < v3["smc_imm"] < counts["smc_imm"]
    assert result["check"] == 0.0                       # compiled rollout == plain C loop, bit for bit
    assert result["check_portable"] == 0.0              # host flags change no number (HOST_FLAGS)
    assert "target: compiled >= 500x reference" in result["table"]
