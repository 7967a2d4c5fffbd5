"""Layers of the project's packages, lowest first (a module imports only from its own package or from a
lower layer; packages of one layer do not import each other):

=====  ===========================================================================================
layer  packages (what they hold)
=====  ===========================================================================================
0      ``model`` (the parameter loader and the EHA's equations, scenarios, sweeps)
1      ``codegen.design`` (linearisation, certificate, tuning, the CasADi graphs)
2      ``codegen.emit`` (the C, the matrices text, the manifest, the tree's files)
3      ``codegen`` (``python -m codegen``: cli, generate, settings, dependencies)
4      ``smcimm.errors``, ``smcimm.interrupt``, ``smcimm.control`` (the numpy SMC/IMM reference)
5      ``smcimm.io`` (resources, generated tree and the plant's names and units, output paths, provenance)
6      ``smcimm.study`` (the timeseries record of a run, its measures, the statistics over seeds): none
       imports the runtime
7      ``smcimm.sim`` (scenario, plant, backends; ``sim.variant_trees`` asks the generator for variants)
8      ``smcimm.sweep``, ``smcimm.figures``, ``smcimm.targets``
9      ``smcimm.report`` (REPRODUCTION.md), ``smcimm.bench``
10     ``smcimm.cli``
11     ``smcimm`` itself and ``smcimm.__main__``
=====  ===========================================================================================

The generated tree sits between the generator and the runtime: the runtime reads generated/ and,
of all its modules, only ``smcimm.sim.variant_trees`` (explicit tooling steps) imports ``codegen``.
The runtime's default path imports neither codegen nor sympy.

Imports are counted at any depth, ``if TYPE_CHECKING:`` blocks included: no import cycle between
modules, no private name imported across modules. An import inside a function carries a comment, on
its line or above the run of imports it belongs to, saying why it is not at the module's top (an
optional dependency, start-up time, the runtime's default path, the figure processes' one matplotlib
import). No folder holds more than :data:`MAX_MODULES` modules (``__init__.py`` not counted).
pyproject.toml installs every package, and each of its package-data patterns matches a file.
"""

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

#: The layers of the module docstring, lowest first; a module belongs to the longest package named here
#: that contains it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("model",),
    ("codegen.design",),
    ("codegen.emit",),
    ("codegen",),
    ("smcimm.errors", "smcimm.interrupt", "smcimm.control"),
    ("smcimm.io",),
    ("smcimm.study",),
    ("smcimm.sim",),
    ("smcimm.sweep", "smcimm.figures", "smcimm.targets"),
    ("smcimm.report", "smcimm.bench"),
    ("smcimm.cli",),
    ("smcimm",),
)
#: The one runtime module that imports the generator.
GENERATOR_DOOR = "smcimm.sim.variant_trees"
#: Most modules in one folder.
MAX_MODULES = 12


def _modules() -> dict[str, Path]:
    modules = {}
    for package, root in ROOTS.items():
        for path in sorted(root.rglob("*.py")):
            parts = [package, *path.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _imports(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, list[str], int]]:
    """(imported module, imported names, line) of every import statement, at any depth (module level,
    inside functions, and the annotation-only ``if TYPE_CHECKING:`` ones)."""
    is_package = path.name == "__init__.py"
    found = []
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    for node in ast.walk(tree):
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


def _package(module: str) -> tuple[int, str]:
    """(layer, package) of ``module``: the longest package of :data:`LAYERS` that contains it."""
    owners = [
        (len(package), layer, package)
        for layer, packages in enumerate(LAYERS)
        for package in packages
        if module == package or module.startswith(package + ".")
    ]
    if not owners:
        raise AssertionError(f"{module}: in no layer of LAYERS")
    _, layer, package = max(owners)
    return layer, package


def _upward(edges: dict[str, set[str]]) -> list[str]:
    """Imports of a module from a higher layer, or from another package of its own layer."""
    wrong = []
    for a, targets in sorted(edges.items()):
        layer_a, package_a = _package(a)
        for b in sorted(targets):
            layer_b, package_b = _package(b)
            if package_b != package_a and layer_b >= layer_a:
                wrong.append(f"{a} (layer {layer_a}) -> {b} (layer {layer_b})")
    return wrong


def _uncommented_local_imports(paths) -> list[str]:
    """Imports inside a function with no comment on their line, nor on the line above them or above the
    run of import statements they open or belong to."""
    found = []
    for path in paths:
        lines = path.read_text(encoding="utf-8").splitlines()
        tree = ast.parse("\n".join(lines), str(path))
        functions = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
        blocks = {id(b): b for f in functions for n in ast.walk(f) for b in _statement_lists(n)}
        for block in blocks.values():
            first = None  # first import of the current run of consecutive imports
            for statement in block:
                if not isinstance(statement, (ast.Import, ast.ImportFrom)):
                    first = None
                    continue
                first = first or statement
                here = lines[statement.lineno - 1]
                above = lines[first.lineno - 2] if first.lineno > 1 else ""
                if "#" not in here and not above.lstrip().startswith("#"):
                    found.append(f"{path}:{statement.lineno}: {here.strip()}")
    return found


def _statement_lists(node: ast.AST) -> list[list[ast.stmt]]:
    """The statement lists directly under ``node`` (body, else, finally, handlers' bodies)."""
    lists = [getattr(node, name, None) for name in ("body", "orelse", "finalbody")]
    lists += [handler.body for handler in getattr(node, "handlers", [])]
    lists += [case.body for case in getattr(node, "cases", [])]
    return [block for block in lists if isinstance(block, list) and block and isinstance(block[0], ast.stmt)]


def _crowded_folders(paths) -> dict[str, int]:
    """Folders holding more than :data:`MAX_MODULES` modules (``__init__.py`` not counted)."""
    counts: dict[Path, int] = {}
    for path in paths:
        if path.name != "__init__.py":
            counts[path.parent] = counts.get(path.parent, 0) + 1
    return {str(folder): n for folder, n in sorted(counts.items()) if n > MAX_MODULES}


def _packaging_problems(setuptools: dict, root: Path) -> list[str]:
    """Packages (folders with an ``__init__.py`` under :data:`ROOTS`) missing from ``[tool.setuptools]``'s
    ``packages``, listed packages with no folder, and ``package-data`` patterns that match no file (paths
    from ``package-dir``, relative to ``root``)."""
    dirs = setuptools["package-dir"]

    def folder(package: str) -> Path:
        head = max(
            (k for k in dirs if k and (package == k or package.startswith(k + "."))), key=len, default=""
        )
        rest = package[len(head) :].lstrip(".").split(".") if package != head else []
        return root.joinpath(dirs[head], *[part for part in rest if part])

    listed = set(setuptools["packages"])
    found = {n for n, path in _modules().items() if path.name == "__init__.py"}
    problems = [f"{n}: a package, not in [tool.setuptools] packages" for n in sorted(found - listed)]
    problems += [f"{n}: in packages, no such folder" for n in sorted(listed) if not folder(n).is_dir()]
    for package, patterns in setuptools.get("package-data", {}).items():
        for pattern in patterns:
            if not any(folder(package).glob(pattern)):
                problems.append(f"package-data {package}: {pattern} matches no file")
    return problems


def test_the_checks_find_a_cycle_a_private_import_an_upward_import_and_a_silent_local_import(
    tmp_path, monkeypatch
):
    """The checks below can fail: on a made-up package with a -> b -> a (b's import annotation-only),
    a private import, a lower layer importing a higher one and a peer, an uncommented import in a
    function (c's two, under one comment, pass) and a crowded folder."""
    package = tmp_path / "toy"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("def f():\n    from toy.b import g\n")
    (package / "b.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from toy.a import _hidden\n"
    )
    (package / "c.py").write_text("def f():\n    # the reason\n    import toy.a\n    import toy.b\n")
    monkeypatch.setitem(ROOTS, "toy", package)
    top = len(LAYERS)
    monkeypatch.setattr(sys.modules[__name__], "LAYERS", (*LAYERS, ("toy",), ("toy.b", "toy.c"), ("toy.a",)))
    edges, private = _graph()
    assert {"toy.a", "toy.b"} in _cycles(edges)
    assert any("_hidden from toy.a" in p for p in private)
    assert [w for w in _upward(edges) if w.startswith("toy")] == [
        f"toy.b (layer {top + 1}) -> toy.a (layer {top + 2})",
        f"toy.c (layer {top + 1}) -> toy.a (layer {top + 2})",
        f"toy.c (layer {top + 1}) -> toy.b (layer {top + 1})",  # a peer of its own layer
    ]
    assert _uncommented_local_imports(sorted(package.glob("*.py"))) == [
        f"{package / 'a.py'}:2: from toy.b import g"
    ]
    setuptools = {"package-dir": {"": "src", "toy": str(package)}, "packages": ["toy", "toy.gone"]}
    setuptools["package-data"] = {"toy": ["*.py", "*.c"]}
    (package / "inner").mkdir()
    (package / "inner" / "__init__.py").write_text("")
    assert [p for p in _packaging_problems(setuptools, REPOSITORY) if "toy" in p] == [
        "toy.inner: a package, not in [tool.setuptools] packages",
        "toy.gone: in packages, no such folder",
        "package-data toy: *.c matches no file",
    ]
    crowd = [package / f"m{i}.py" for i in range(MAX_MODULES + 1)]
    assert _crowded_folders([package / "__init__.py", *crowd[:-1]]) == {}
    assert _crowded_folders(crowd) == {str(package): MAX_MODULES + 1}


def test_no_import_cycles():
    assert [sorted(c) for c in _cycles(_graph()[0])] == []


def test_no_private_names_imported_across_modules():
    assert _graph()[1] == []


def test_layers_point_down():
    """No module imports from a higher layer of :data:`LAYERS`, or from another package of its own."""
    assert _upward(_graph()[0]) == []


def test_only_the_generator_door_of_the_runtime_imports_codegen():
    """model imports neither codegen nor smcimm (the layers); codegen never imports smcimm (the
    layers); of the runtime, only :data:`GENERATOR_DOOR` (explicit generation steps) imports codegen."""
    edges = _graph()[0]
    assert sorted(
        a
        for a, targets in edges.items()
        if a.startswith("smcimm") and any(b.startswith("codegen") for b in targets)
    ) == [GENERATOR_DOOR]


def test_every_import_inside_a_function_says_why():
    """An import inside a function has a comment on its line or the line above (why not at the top)."""
    assert _uncommented_local_imports(_modules().values()) == []


def test_pyproject_lists_every_package_and_its_data():
    """Every package of the tree is installed (``[tool.setuptools] packages``) with its data files."""
    setuptools = tomllib.loads((REPOSITORY / "pyproject.toml").read_text(encoding="utf-8"))["tool"][
        "setuptools"
    ]
    assert _packaging_problems(setuptools, REPOSITORY) == []


def test_no_folder_holds_more_than_twelve_modules():
    assert _crowded_folders(_modules().values()) == {}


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
            "smcimm.study.metrics, smcimm.figures.paper, smcimm.sweep.runner, smcimm.report.reproduction, "
            "smcimm.study.statistics, smcimm.report.readings, smcimm.figures.readings, smcimm.targets, "
            "smcimm.targets.run",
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
