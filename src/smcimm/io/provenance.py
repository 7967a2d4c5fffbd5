"""Where a result came from: package version, generated code, input files, backend, precision, command.

Every result file carries :func:`provenance` (``metrics.json``, ``bench.json``), its columns
(:data:`CSV_COLUMNS`, the sweep's results table) or :func:`provenance_markdown` (REPRODUCTION.md), so
that two runs of different models can be told apart from their files alone.
"""

from __future__ import annotations

import hashlib
import shlex
from collections.abc import Iterable, Mapping, Sequence
from importlib import metadata
from pathlib import Path

import tomllib

from model.parameters import load_parameters
from smcimm.io.matrices import load_matrices

__all__ = [
    "PRECISION",
    "PRECISIONS",
    "CSV_COLUMNS",
    "package_version",
    "sha256_of",
    "command_line",
    "provenance",
    "csv_columns",
    "sweep_columns",
    "provenance_markdown",
]

#: Default floating-point type of the simulation's controller (the generated C's ``casadi_real`` and
#: numpy's float64); ``--precision single`` runs the float32 embedded API instead, and the records
#: carry the precision that ran.
PRECISION = "double"
#: Accepted values of ``--precision``.
PRECISIONS = ("double", "single")
_REPOSITORY = Path(__file__).resolve().parents[3]
#: Provenance columns of the sweep's results table (after its key and measurement columns).
CSV_COLUMNS = (
    "package_version",
    "generated_source_hash",
    "scenario_sha256",
    "parameters_sha256",
    "precision",
    "command",
)


def package_version() -> str:
    """The installed distribution's version, else ``project.version`` of the checkout's pyproject.toml."""
    try:
        return metadata.version("smcimm")
    except metadata.PackageNotFoundError:
        pass
    try:
        return str(
            tomllib.loads((_REPOSITORY / "pyproject.toml").read_text(encoding="utf-8"))["project"]["version"]
        )
    except (OSError, KeyError, ValueError):
        return "unknown"


def sha256_of(content: bytes) -> str:
    """``sha256:<hex>`` of ``content``."""
    return "sha256:" + hashlib.sha256(content).hexdigest()


def command_line(program: str, argv: Sequence[str]) -> str:
    """The command as typed, e.g. ``python -m smcimm reproduce --seeds 2`` (shell-quoted)."""
    return " ".join([program, *(shlex.quote(str(a)) for a in argv)])


def _display(path: str | Path) -> str:
    """``path`` relative to the checkout when inside it (no machine-specific prefix), else absolute."""
    resolved = Path(path).resolve()
    try:
        return resolved.relative_to(_REPOSITORY).as_posix()
    except ValueError:
        return str(resolved)


def _file_entry(path: str | Path, content: bytes | None) -> dict[str, str]:
    content = content if content else Path(path).read_bytes()
    return {"path": _display(path), "sha256": sha256_of(content)}


def provenance(scenario, backend: str, command: str, precision: str = PRECISION) -> dict:
    """The provenance record of a run of ``scenario`` (an :class:`smcimm.sim.scenario.Scenario`).

    Parameters
    ----------
    scenario : Scenario
        Its file's bytes, its parameter file and its generated matrices are recorded.
    backend : str
        ``compiled`` or ``reference``.
    command : str
        :func:`command_line` of the run.
    precision : str

    Returns
    -------
    dict
        ``package_version``, ``generated_source_hash`` (the inputs hash of ``generated/eha_matrices.json``,
        whose matrices and compiled code the run used: the runtime refuses a stale tree, so it is also the
        hash in the banners of the C that ran), ``scenario`` and ``parameters`` (each ``{"path", "sha256"}``),
        ``backend``, ``precision``, ``command``.
    """
    return {
        "package_version": package_version(),
        "generated_source_hash": scenario.matrices.source_hash,
        "scenario": _file_entry(scenario.path, scenario.source),
        "parameters": _file_entry(scenario.parameters.path, scenario.parameters.source),
        "backend": backend,
        "precision": precision,
        "command": command,
    }


def csv_columns(record: Mapping) -> dict[str, str]:
    """:data:`CSV_COLUMNS` of a :func:`provenance` record (the backend is already a key column)."""
    return {
        "package_version": record["package_version"],
        "generated_source_hash": record["generated_source_hash"],
        "scenario_sha256": record["scenario"]["sha256"],
        "parameters_sha256": record["parameters"]["sha256"],
        "precision": record["precision"],
        "command": record["command"],
    }


def sweep_columns(base_scenario: str | Path, command: str, precision: str = PRECISION) -> dict[str, str]:
    """:data:`CSV_COLUMNS` of a sweep over variants of ``base_scenario`` (default parameters and matrices),
    run in ``precision``."""
    parameters = load_parameters()
    return {
        "package_version": package_version(),
        "generated_source_hash": load_matrices().source_hash,
        "scenario_sha256": sha256_of(Path(base_scenario).read_bytes()),
        "parameters_sha256": sha256_of(parameters.source),
        "precision": precision,
        "command": command,
    }


def provenance_markdown(rows: Iterable[Mapping], command: str) -> str:
    """A "Provenance" section: the distinct provenance values of ``rows`` and the report's command."""
    rows = list(rows)
    lines = [
        "## Provenance\n",
        f"Report written by `{command}` with smcimm {package_version()}. The rows it summarises came from:\n",
        "| column | values in the rows |",
        "|---|---|",
    ]
    for column in ("backend", *CSV_COLUMNS):
        values = sorted({str(row.get(column) or "(not recorded)") for row in rows})
        lines.append(f"| {column} | {', '.join(f'`{v}`' for v in values)} |")
    return "\n".join(lines) + "\n"
