"""Artifacts: the library carries the source hash of its generated tree; a stale tree (its manifest
records other generator inputs than the files present) is an error, never compiled; --no-build refuses
a missing library; builds are atomic under concurrency and killed compiles; a generation killed
midway leaves the previous tree intact.

The library of the current tree comes from the session's build directory (compiled once per session);
every test copies it into its own build directory, or uses a fake compiler script. The concurrent-build
test (a few builder processes compiling at once) runs with ``-m slow``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main as codegen_main
from codegen.emit.tree import write_tree
from codegen.generate import build_outputs
from model.parameters import load_parameters
from smcimm.io import resources
from smcimm.io.generated_manifest import MANIFEST_FILE, StaleGeneratedError, load_manifest, stale_inputs
from smcimm.sim.compiled.library import (
    LibraryPolicy,
    LibraryRefusedError,
    build_library,
    library_files,
    library_for,
    library_hashes,
    library_path,
    load_function,
)
from smcimm.sim.compiled.toolchain import CompileError, CompileSettings
from tests.conftest import REPOSITORY, mode_names, model_scenario, scenario_data

LIBRARY_SOURCES = ("smcimm_step.c", "smcimm_step.h", "smcimm_rollout.c")

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)

BUILDERS = 3
STALE = "sha256:" + "5" * 64  # the hash a stale generated/ carries in these tests


def _short(source_hash: str) -> str:
    return source_hash[: 7 + 16]


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {
        p.relative_to(directory).as_posix(): p.read_bytes()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


def _script(path: Path, body: str) -> Path:
    path.write_text("#!/bin/sh\n" + textwrap.dedent(body))
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


# --- fixtures: the tree `python -m codegen` writes now, a stale copy, the library of the current one ---


@pytest.fixture(scope="module")
def current():
    """(files, document) of the current sources, exactly what `python -m codegen` writes."""
    files, _, document = build_outputs(load_parameters())
    return files, document


@pytest.fixture(scope="module")
def gen_current(current, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen-current") / "generated"
    write_tree(current[0], out)
    return out


def _stale_files(current) -> dict[str, bytes]:
    """The tree as the generator wrote it before codegen/emit/casadi_c.py was edited: another banner hash,
    and the manifest records another digest of that file."""
    expected = current[1]["source_hash"].encode()
    files = {name: content.replace(expected, STALE.encode()) for name, content in current[0].items()}
    manifest = json.loads(files[MANIFEST_FILE])
    manifest["inputs"]["files"]["codegen/emit/casadi_c.py"] = "sha256:" + "0" * 64
    files[MANIFEST_FILE] = (json.dumps(manifest, indent=2) + "\n").encode()
    return files


@pytest.fixture
def gen_stale(current, tmp_path) -> Path:
    """generated/ as the generator wrote it before the sources were edited."""
    out = tmp_path / "stale-generated"
    write_tree(_stale_files(current), out)
    return out


_BUILDER = """
import sys, time
from pathlib import Path
ready, go, generated, build = map(Path, sys.argv[1:5])
from smcimm.sim.compiled.library import build_library
ready.touch()
while not go.exists():
    time.sleep(0.002)
print(build_library(generated_dir=generated, build_dir=build))
"""

_READER = """
import ctypes, hashlib, sys, time
from pathlib import Path
build, copies, go, done = map(Path, sys.argv[1:5])
seen, failures = {}, []
while not go.exists():
    time.sleep(0.001)
while True:
    finished = done.exists()
    for path in build.glob("libsmcimm_*.so"):           # the final names only
        data = path.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        if digest not in seen:                          # dlopen a private copy: really loaded, not cached
            copy = copies / f"{len(seen)}.so"
            copy.write_bytes(data)
            try:
                ctypes.CDLL(str(copy))
                seen[digest] = "ok"
            except OSError as exc:
                seen[digest] = "failed"
                failures.append(f"{path.name} ({len(data)} bytes): {exc}")
    if finished:
        break
    time.sleep(0.002)
print(len(seen), len(failures))
print("\\n".join(failures))
"""


_LOGGING_CC = """\
out=""; prev=""
for a in "$@"; do [ "$prev" = "-o" ] && out="$a"; prev="$a"; done
start=$(date +%s.%N)
"$REAL_CC" "$@"; rc=$?
echo "$start $(date +%s.%N) $out" >> "$CC_LOG"
exit $rc
"""


@pytest.fixture(scope="module")
def concurrent_build(gen_current, tmp_path_factory):
    """BUILDERS processes build the library into one empty directory at the same moment, while a reader
    process loads whatever appears under a final library name. The compiler ($CC) is the real one behind
    a wrapper logging (start, end, output file) of each run."""
    base = tmp_path_factory.mktemp("concurrent")
    build, copies, go, done, log = (
        base / "build",
        base / "copies",
        base / "go",
        base / "done",
        base / "cc.log",
    )
    copies.mkdir()
    env = dict(
        os.environ,
        CC=str(_script(base / "logging-cc", _LOGGING_CC)),
        CC_LOG=str(log),
        REAL_CC=shutil.which("cc") or shutil.which("gcc"),
    )
    reader = subprocess.Popen(
        [sys.executable, "-c", _READER, str(build), str(copies), str(go), str(done)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    builders = [
        subprocess.Popen(
            [sys.executable, "-c", _BUILDER, str(base / f"ready{i}"), str(go), str(gen_current), str(build)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in range(BUILDERS)
    ]
    while not all((base / f"ready{i}").exists() for i in range(BUILDERS)):
        assert all(p.poll() is None for p in builders), [p.communicate() for p in builders]
        time.sleep(0.01)
    go.touch()
    results = [p.communicate(timeout=600) + (p.returncode,) for p in builders]
    done.touch()
    read = reader.communicate(timeout=60) + (reader.returncode,)
    runs = [line.split() for line in log.read_text().splitlines()] if log.exists() else []
    return build, results, read, runs


@pytest.fixture(scope="module")
def built(gen_current) -> Path:
    """The library of the current sources, in the session's build directory: the library of generated/
    that the rest of the suite loads, so compiled once per session (the concurrent builders above compile
    their own, in the slow run)."""
    return build_library(generated_dir=gen_current, build_dir=resources.build_dir())


def _build_dir_with(tmp_path: Path, *libraries: tuple[Path, str]) -> Path:
    """A build directory holding copies of ``libraries`` ((source, name) pairs)."""
    directory = tmp_path / "build"
    directory.mkdir()
    for source, name in libraries:
        shutil.copy2(source, directory / name)
    return directory


@pytest.fixture
def no_compiler(tmp_path) -> CompileSettings:
    """Settings whose compiler does not exist (default flags, so the default library name): a test
    passing them proves nothing was compiled."""
    return CompileSettings.host(compiler=str(tmp_path / "no-such-cc"))


@pytest.fixture
def copying_compiler(tmp_path, built):
    """A fake compiler that 'builds' by copying the real library and logs the source hash it was given."""
    log = tmp_path / "cc.log"
    cc = _script(
        tmp_path / "copy-cc",
        f"""\
        out=""; src=""; prev=""
        for a in "$@"; do
            [ "$prev" = "-o" ] && out="$a"
            case "$a" in *.c) src="$a";; esac
            prev="$a"
        done
        grep -o -m1 'Inputs sha256:[0-9a-f]*' "$src" >> "{log}"
        cp "{built}" "$out"
        """,
    )
    return CompileSettings.host(compiler=str(cc)), log


def _short_rollout(generated: Path, library_file: Path) -> dict[str, np.ndarray]:
    from smcimm.sim.compiled.rollout import ImmInit, Tuning, rollout_compiled
    from smcimm.sim.simulate import rollout_inputs

    inputs, n = rollout_inputs(model_scenario(), 3), 111
    return rollout_compiled(
        "smc_imm",
        inputs.desired[: n + 1],
        inputs.process_noise[:n],
        inputs.measurement_noise[:n],
        inputs.mode_index[:n],
        inputs.plant_coefficients,
        inputs.initial_state,
        ImmInit(inputs.initial_estimate),
        Tuning(),
        generated_dir=generated,
        library=library_file,
    )


# --- 1. the library carries the tree's source hash; a stale tree is an error; --no-build refuses ---


def test_library_carries_the_source_hash_of_its_current_tree(current, gen_current, built):
    expected = current[1]["source_hash"]
    manifest = load_manifest(gen_current)
    assert manifest.source_hash == expected and stale_inputs(manifest) == []
    assert all(f"Inputs {expected}".encode() in library_files(manifest)[name] for name in LIBRARY_SOURCES)
    assert built.name.startswith(f"libsmcimm_{expected[7:23]}_")
    assert library_for(gen_current, LibraryPolicy(build=False, build_dir=built.parent)) == built


@pytest.mark.parametrize("build", [True, False], ids=["default", "no-build"])
def test_current_library_present_is_loaded_without_compiling(
    build, gen_current, built, tmp_path, no_compiler, capsys
):
    directory = _build_dir_with(tmp_path, (built, built.name))
    path = library_for(gen_current, LibraryPolicy(build=build, settings=no_compiler, build_dir=directory))
    assert path == directory / built.name
    assert capsys.readouterr().err == ""
    out = _short_rollout(gen_current, path)
    assert np.isfinite(out["u"]).all() and out["mu"].shape == (111, len(mode_names()))


@pytest.mark.parametrize("build", [True, False], ids=["default", "no-build"])
def test_stale_generated_is_an_error_never_compiled(
    build, current, gen_stale, built, tmp_path, copying_compiler
):
    settings, log = copying_compiler
    directory = _build_dir_with(tmp_path, (built, built.name))  # even with the current library there
    with pytest.raises(StaleGeneratedError) as info:
        library_for(gen_stale, LibraryPolicy(build=build, settings=settings, build_dir=directory))
    message = str(info.value)
    assert "\n" not in message and str(gen_stale) in message and "stale" in message
    assert "codegen/emit/casadi_c.py" in message and "python -m codegen" in message
    assert not log.exists() and sorted(p.name for p in directory.iterdir()) == [built.name]


def test_stale_inputs_names_changed_new_and_missing_files_parameters_and_versions(gen_current, tmp_path):
    """The comparison behind the staleness check, on manifests recording other inputs than the files."""

    def stale_with(change) -> list[str]:
        tree = tmp_path / f"tree{len(list(tmp_path.iterdir()))}"
        shutil.copytree(gen_current, tree)
        document = json.loads((tree / MANIFEST_FILE).read_text())
        change(document["inputs"])
        (tree / MANIFEST_FILE).write_text(json.dumps(document))
        return stale_inputs(load_manifest(tree))

    assert stale_with(lambda i: None) == []
    assert stale_with(lambda i: i["files"].update({"model/eha/equations.py": "sha256:" + "1" * 64})) == [
        "model/eha/equations.py"
    ]
    assert stale_with(lambda i: i["files"].pop("codegen/emit/casadi_c.py")) == [
        "codegen/emit/casadi_c.py"
    ]  # a new file
    assert stale_with(lambda i: i["files"].update({"codegen/gone.py": "sha256:" + "2" * 64})) == [
        "codegen/gone.py"
    ]
    assert stale_with(lambda i: i["parameters"].update({"sha256": "sha256:" + "3" * 64})) == [
        "model/eha/eha.toml"
    ]
    assert stale_with(lambda i: i["parameters"].update({"file": None, "sha256": "x"})) == []  # --params FILE
    changed = stale_with(lambda i: i["versions"].update({"casadi": "0.0"}))
    assert len(changed) == 1 and changed[0].startswith("casadi 0.0 (installed: ")


def test_library_of_another_hash_is_rebuilt(current, gen_current, built, tmp_path, copying_compiler):
    settings, log = copying_compiler
    old = library_path(
        {name: content for name, content in _stale_files(current).items() if name in LIBRARY_SOURCES}
    )
    directory = _build_dir_with(tmp_path, (built, old.name))  # only a library of an older hash
    path = library_for(gen_current, LibraryPolicy(settings=settings, build_dir=directory))
    assert path == directory / built.name != directory / old.name
    assert log.read_text().splitlines() == [f"Inputs {current[1]['source_hash']}"]
    assert load_function(str(path), "smc_rollout_10").name_in()[0] == "state"


def test_no_build_refuses_a_library_of_another_hash(current, gen_current, built, tmp_path, copying_compiler):
    settings, log = copying_compiler
    old = library_path(
        {name: content for name, content in _stale_files(current).items() if name in LIBRARY_SOURCES}
    )
    directory = _build_dir_with(tmp_path, (built, old.name))
    before = sorted(p.name for p in directory.iterdir())
    with pytest.raises(LibraryRefusedError) as info:
        library_for(gen_current, LibraryPolicy(build=False, settings=settings, build_dir=directory))
    message = str(info.value)
    assert "\n" not in message and "--no-build" in message and "python -m smcimm build" in message
    assert f"found libraries of source hash: {_short(STALE)}" in message
    assert _short(current[1]["source_hash"]) in message and built.name in message
    assert not log.exists() and sorted(p.name for p in directory.iterdir()) == before


def test_no_build_refuses_an_empty_build_directory(current, gen_current, tmp_path, copying_compiler):
    settings, log = copying_compiler
    directory = tmp_path / "never-built"
    with pytest.raises(LibraryRefusedError, match=r"found libraries of source hash: none") as info:
        library_for(gen_current, LibraryPolicy(build=False, settings=settings, build_dir=directory))
    assert _short(current[1]["source_hash"]) in str(info.value)
    assert not log.exists() and not directory.exists()


# --- the command line: --no-build or a stale generated/ exits 2 and writes nothing ---


@pytest.fixture
def sentinel_cc(tmp_path, monkeypatch) -> Path:
    """$CC is a script that leaves a marker: the marker's absence proves no compiler was invoked."""
    marker = tmp_path / "compiler-invoked"
    monkeypatch.setenv("CC", str(_script(tmp_path / "sentinel-cc", f'touch "{marker}"\nexit 1\n')))
    return marker


def _point_at(monkeypatch, generated: Path, build: Path) -> None:
    import smcimm.io.matrices

    monkeypatch.setattr(resources, "generated_dir", lambda: generated)
    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(build))
    monkeypatch.setattr(smcimm.io.matrices, "DEFAULT_MATRICES_FILE", generated / "eha_matrices.json")


COMMANDS = {  # (out, directory holding short.toml and grid.toml for the generated modes) -> arguments
    "reproduce": lambda out, inputs: [
        "reproduce",
        "--no-build",
        "--seeds",
        "1",
        "--scenario",
        str(inputs / "short.toml"),
        "--out",
        str(out),
    ],
    "bench": lambda out, inputs: [
        "bench",
        "--no-build",
        "--steps",
        "10",
        "--reference-steps",
        "10",
        "--out",
        str(out),
    ],
    "sweep": lambda out, inputs: [
        "sweep",
        "--no-build",
        "--seeds",
        "1",
        "--grid",
        str(inputs / "grid.toml"),
        "--results",
        str(out / "sweep.csv"),
    ],
}


def _short_scenario(path: Path) -> Path:
    from smcimm.sim.scenario import to_toml

    data = scenario_data(1000, intervals=2)
    path.write_text(to_toml(data), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def command_inputs(tmp_path_factory) -> Path:
    """A short scenario and a one-variant grid on it, for the generated modes."""
    directory = tmp_path_factory.mktemp("command-inputs")
    _short_scenario(directory / "short.toml")
    (directory / "grid.toml").write_text(
        'name = "test"\nbase = "short.toml"\nseeds = 1\n[[variant]]\n'
        'name = "paper-default"\nfactor = "reference"\nset = {}\n'
    )
    return directory


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("situation", ["no library", "stale generated"])
def test_cli_no_build_or_stale_exits_2_and_writes_nothing(
    command,
    situation,
    current,
    gen_current,
    built,
    tmp_path,
    monkeypatch,
    sentinel_cc,
    capsys,
    command_inputs,
):
    from smcimm.cli.main import main

    if situation == "no library":
        generated, build = gen_current, tmp_path / "empty-build"
        expected = ["--no-build", "found libraries of source hash: none", _short(current[1]["source_hash"])]
    else:
        generated = tmp_path / "stale"
        write_tree(_stale_files(current), generated)
        build = _build_dir_with(tmp_path, (built, built.name))
        expected = [str(generated), "stale", "codegen/emit/casadi_c.py", "python -m codegen"]
    _point_at(monkeypatch, generated, build)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    out = tmp_path / "out"
    assert main(COMMANDS[command](out, command_inputs)) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1, error
    assert error[0].startswith(f"smcimm {command}: error:")
    assert all(text in error[0] for text in expected), error[0]
    assert not sentinel_cc.exists() and not out.exists()
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


# --- 2. concurrent builds and killed compiles never leave a half-written library ---


@pytest.mark.slow  # three real compiles at once
def test_concurrent_builds_leave_one_complete_library(concurrent_build, gen_current):
    build, results, (read_out, read_err, read_rc), runs = concurrent_build
    assert [rc for _, _, rc in results] == [0] * BUILDERS, results
    paths = {Path(out.strip()) for out, _, _ in results}
    assert len(paths) == 1
    path = paths.pop()
    assert len(runs) == BUILDERS  # every builder compiled ...
    assert max(float(start) for start, _, _ in runs) < min(float(end) for _, end, _ in runs)  # ... at once
    outputs = [Path(output) for _, _, output in runs]  # into its own temporary file beside
    assert len(set(outputs)) == BUILDERS and path not in outputs  # the library, hidden
    assert all(o.parent == build and o.name.startswith(f".{path.name}.") for o in outputs)
    assert sorted(p.name for p in build.iterdir()) == [path.name]  # no temporary file or directory left
    assert read_rc == 0, read_err
    distinct, failures = map(int, read_out.splitlines()[0].split())
    assert failures == 0, read_out  # never a partial file under a final name
    assert 1 <= distinct <= BUILDERS
    assert path == library_path(library_files(load_manifest(gen_current)), build)
    out = _short_rollout(gen_current, path)  # the library loads and runs
    assert np.isfinite(out["x"]).all() and np.isfinite(out["u"]).all()


_HALF_WRITTEN = """\
out=""; prev=""
for a in "$@"; do [ "$prev" = "-o" ] && out="$a"; prev="$a"; done
printf '\\177ELF half of a library' > "$out"
"""


@pytest.mark.parametrize("death", ["exit 1", "kill -KILL $$"], ids=["fails", "killed"])
def test_failed_or_killed_compile_leaves_no_library(death, gen_current, tmp_path):
    cc = _script(tmp_path / "broken-cc", _HALF_WRITTEN + death + "\n")
    directory = tmp_path / "build"
    with pytest.raises(CompileError):
        build_library(gen_current, directory, settings=CompileSettings.host(compiler=str(cc)))
    assert list(directory.iterdir()) == []  # nothing at the final path, no temp left


def test_builder_killed_mid_compile_leaves_no_library_and_the_next_build_recovers(
    current, gen_current, tmp_path, copying_compiler
):
    cc = _script(tmp_path / "killer-cc", _HALF_WRITTEN + "kill -KILL $PPID\n")  # kills the Python builder
    directory = tmp_path / "build"
    code = (
        "import sys; from smcimm.sim.compiled.toolchain import CompileSettings; "
        "from smcimm.sim.compiled.library import build_library; "
        "build_library(sys.argv[1], sys.argv[2], settings=CompileSettings.host(compiler=sys.argv[3]))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, str(gen_current), str(directory), str(cc)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == -signal.SIGKILL, result.stderr
    leftovers = sorted(p.name for p in directory.iterdir())
    assert leftovers and all(name.startswith(".") for name in leftovers)  # hidden temporaries only
    assert library_hashes(directory) == []
    settings, log = copying_compiler
    path = library_for(gen_current, LibraryPolicy(settings=settings, build_dir=directory))
    expected = current[1]["source_hash"]
    assert log.read_text().splitlines() == [f"Inputs {expected}"] and library_hashes(directory) == [
        _short(expected)
    ]
    assert path.name.startswith(f"libsmcimm_{expected[7:23]}_")
    assert load_function(str(path), "smc_step").name_out() == ["u", "y_hold_next"]


# --- 3. a generation killed midway leaves the previous generated/ intact ---

_SITECUSTOMIZE = """\
import os, pathlib, signal

_spec = os.environ.get("SMCIMM_TEST_KILL_AT")
if _spec:
    _kind, _nth = _spec.split(":")
    _target = os.environ["SMCIMM_TEST_KILL_DIR"]
    _calls = [0]

    def _tick():
        _calls[0] += 1
        if _calls[0] == int(_nth):
            os.kill(os.getpid(), signal.SIGKILL)

    if _kind == "write":            # kill after the n-th file written into the staging directory
        _write = pathlib.Path.write_bytes

        def _write_bytes(self, data):
            result = _write(self, data)
            if any(d.name.startswith(f".{_target}.tmp-") for d in self.parents):  # subfolders too
                _tick()
            return result

        pathlib.Path.write_bytes = _write_bytes
    else:                           # kill just before the n-th rename of the output or staging tree
        _replace = os.replace

        def _os_replace(src, dst, *args, **kwargs):
            name = os.path.basename(os.fspath(src))
            if name == _target or name.startswith(f".{_target}.tmp-"):
                _tick()
            return _replace(src, dst, *args, **kwargs)

        os.replace = _os_replace
"""


def _killed_codegen(tmp_path: Path, out: Path, kill_at: str) -> subprocess.CompletedProcess:
    """``python -m codegen --out OUT`` SIGKILLed at ``kill_at`` (``write:N`` or ``replace:N``)."""
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(_SITECUSTOMIZE)
    env = dict(
        os.environ,
        SMCIMM_TEST_KILL_AT=kill_at,
        SMCIMM_TEST_KILL_DIR=out.name,
        PYTHONPATH=os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])),
    )
    return subprocess.run(
        [sys.executable, "-m", "codegen", "--out", str(out), "--quiet"],
        cwd=REPOSITORY,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize(
    "kill_at",
    [
        pytest.param("write:4", id="half-staged"),
        # slow: a second killed generation in a subprocess; the window between the renames is below
        pytest.param("replace:1", id="staged-not-swapped", marks=pytest.mark.slow),
    ],
)
def test_generation_killed_midway_leaves_previous_tree_and_next_run_recovers(kill_at, current, tmp_path):
    work = tmp_path / "work"
    out = work / "gen"
    write_tree(_stale_files(current), out)  # the previous tree differs from the new
    before = _snapshot(out)
    result = _killed_codegen(tmp_path, out, kill_at)
    assert result.returncode == -signal.SIGKILL, result.stderr
    assert _snapshot(out) == before  # byte-identical
    leftovers = sorted(p for p in work.iterdir() if p != out)
    assert len(leftovers) == 1 and leftovers[0].name.startswith(".gen.tmp-")  # the killed run's staging
    staged = _snapshot(leftovers[0])
    assert len(staged) == (4 if kill_at == "write:4" else len(current[0]))  # the kill point was reached
    assert codegen_main(["--out", str(out), "--quiet"]) == 0  # next run: leftover ignored
    assert codegen_main(["--out", str(out), "--check"]) == 0
    assert _snapshot(out) == current[0]
    assert sorted(p for p in work.iterdir() if p != out) == leftovers  # nothing new left beside it


@pytest.mark.slow  # a killed generation in a subprocess (in-process: tests/codegen/test_codegen_cli.py)
def test_generation_killed_between_the_renames_keeps_previous_tree_aside_and_next_run_recovers(
    current, tmp_path
):
    """The one window where DIR itself is absent: DIR has been renamed to its backup and the staging
    tree not yet renamed into place. The previous tree is intact (as the backup) and the next run
    completes the swap."""
    work = tmp_path / "work"
    out = work / "gen"
    write_tree(_stale_files(current), out)
    before = _snapshot(out)
    result = _killed_codegen(tmp_path, out, "replace:2")
    assert result.returncode == -signal.SIGKILL, result.stderr
    assert not out.exists() and _snapshot(work / ".gen.previous") == before
    assert codegen_main(["--out", str(out), "--quiet"]) == 0
    assert codegen_main(["--out", str(out), "--check"]) == 0
    assert _snapshot(out) == current[0] and not (work / ".gen.previous").exists()
