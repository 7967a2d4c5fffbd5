"""Layers: model <- codegen -> generated/ -> smcimm. The runtime's default path imports neither codegen
nor sympy; no import cycles between modules (module- and function-level imports alike); no private
name imported across modules; only ``smcimm.io.variant_trees`` (explicit tooling steps) reaches the
generator."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib

from tests.conftest import REPOSITORY

ROOTS = {
    "smcimm": REPOSITORY / "src" / "smcimm",
    "codegen": REPOSITORY / "codegen",
    "model": REPOSITORY / "model",
}


def _modules() -> dict[str, Path]:
    modules = {}
    for package, root in ROOTS.items():
        for path in sorted(root.rglob("*.py")):
            parts = [package, *path.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _type_checking_blocks(tree: ast.AST) -> set[int]:
    """ids of the nodes under ``if TYPE_CHECKING:``: imports for annotations only, never executed."""
    skipped = set()
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.If)
            and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING"
        ):
            skipped |= {id(child) for statement in node.body for child in ast.walk(statement)}
    return skipped


def _imports(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, list[str], int]]:
    """(imported module, imported names, line) of every executed import statement, at any depth
    (module level and inside functions; not the annotation-only ``if TYPE_CHECKING:`` ones)."""
    is_package = path.name == "__init__.py"
    found = []
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    skipped = _type_checking_blocks(tree)
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            found += [(alias.name, [], node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = name.split(".")[: len(name.split(".")) - node.level + (1 if is_package else 0)]
                base = ".".join([*parent, base] if base else parent)
            found.append((base, [alias.name for alias in node.names], node.lineno))
    return found


def _graph() -> tuple[dict[str, set[str]], list[str]]:
    """Edges between the project's modules, and the private names imported from another module."""
    modules = _modules()
    edges: dict[str, set[str]] = {m: set() for m in modules}
    private = []
    for name, path in modules.items():
        for target, names, line in _imports(name, path, modules):
            for imported in names or [None]:
                submodule = f"{target}.{imported}" if imported else None
                if submodule in modules:
                    edges[name].add(submodule)
                elif target in modules:
                    edges[name].add(target)
                    if imported and imported.startswith("_") and not imported.startswith("__"):
                        private.append(f"{path.name}:{line}: {imported} from {target}")
            if not names and target in modules:
                edges[name].add(target)
    return {k: v - {k} for k, v in edges.items()}, private


def _cycles(edges: dict[str, set[str]]) -> list[set[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(component)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return components


def test_the_cycle_finder_finds_a_cycle_and_a_private_import(tmp_path, monkeypatch):
    """The checks below can fail: on a made-up package with a -> b -> a and a private import."""
    package = tmp_path / "toy"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("def f():\n    from toy.b import g\n")
    (package / "b.py").write_text("from toy.a import _hidden\n")
    monkeypatch.setitem(ROOTS, "toy", package)
    edges, private = _graph()
    assert {"toy.a", "toy.b"} in _cycles(edges)
    assert any("_hidden from toy.a" in p for p in private)


def test_no_import_cycles():
    assert [sorted(c) for c in _cycles(_graph()[0])] == []


def test_no_private_names_imported_across_modules():
    assert _graph()[1] == []


def test_layers_point_down():
    """model imports neither codegen nor smcimm; codegen never imports smcimm; of the runtime, only
    smcimm.io.variant_trees (explicit generation steps) imports codegen."""
    edges = _graph()[0]
    wrong = [
        f"{a} -> {b}"
        for a, targets in edges.items()
        for b in targets
        if (a.startswith("model") and not b.startswith("model"))
        or (a.startswith("codegen") and b.startswith("smcimm"))
        or (a.startswith("smcimm") and b.startswith("codegen") and a != "smcimm.io.variant_trees")
    ]
    assert wrong == []


_LOADED = """
import json, sys
{body}
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("codegen", "sympy", "dask"))))
"""


def _loaded_after(body: str, cwd: Path) -> list[str]:
    result = subprocess.run(
        [sys.executable, "-c", _LOADED.format(body=body)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.splitlines()[-1])


def test_runtime_modules_import_neither_codegen_nor_sympy(tmp_path):
    assert (
        _loaded_after(
            "import smcimm, smcimm.sim.compiled, smcimm.sim.simulate, smcimm.cli.main, smcimm.sim.scenario, "
            "smcimm.study.metrics, smcimm.figures.paper, smcimm.sweep.runner, smcimm.study.report, "
            "smcimm.study.statistics, "
            "smcimm.study.report_readings, smcimm.figures.readings, smcimm.targets, smcimm.targets.run",
            tmp_path,
        )
        == []
    )


def test_reproduce_default_path_imports_neither_codegen_nor_sympy_nor_dask(tmp_path):
    """`python -m smcimm reproduce` (compiled backend, figures) on a short scenario, in a fresh process."""
    from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, to_toml

    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text(encoding="utf-8"))
    data["time"]["steps"] = 1000
    data["faults"] = [{"mode": "normal", "start": 0.0, "end": 0.1}]
    (tmp_path / "short.toml").write_text(to_toml(data), encoding="utf-8")
    body = (
        "from smcimm.cli.main import main\n"
        "assert main(['reproduce', '--seeds', '1', '--scenario', 'short.toml', '--out', 'out']) == 0"
    )
    assert _loaded_after(body, tmp_path) == []
    assert (tmp_path / "out" / "metrics.json").is_file()


@pytest.mark.parametrize("command", [["-m", "codegen", "--help"], ["-m", "smcimm", "--help"]])
def test_entry_points_run_from_another_directory(command, tmp_path):
    result = subprocess.run(
        [sys.executable, *command], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert result.returncode == 0, result.stderr
