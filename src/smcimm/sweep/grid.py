"""The sweep's grid file: a base scenario and its variants, each a set of dotted keys replaced.

A variant's ``cell`` is a content hash of the base scenario, its overrides and the generated
matrices: a changed variant is a new cell, an unchanged one keeps its rows in the results table.
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from model.errors import ModelInputError, parse_toml, read_toml
from smcimm.io import resources
from smcimm.io.matrices import load_matrices
from smcimm.sim.scenario import parse_scenario
from smcimm.sim.scenario_types import ScenarioError

__all__ = [
    "GridError",
    "Variant",
    "Grid",
    "load_grid",
    "apply_overrides",
    "variant_scenario",
    "DEFAULT_GRID_FILE",
]

DEFAULT_GRID_FILE = resources.sweeps_dir() / "readings.toml"


class GridError(ModelInputError):
    """The sweep grid file is invalid (one line: file, key, expectation)."""


@dataclass(frozen=True)
class Variant:
    """One scenario variant: ``overrides`` maps dotted scenario keys to values."""

    name: str
    factor: str
    overrides: dict
    cell: str  # content hash: base scenario + overrides (+ generated matrices)


@dataclass(frozen=True)
class Grid:
    """A validated grid file."""

    path: Path
    name: str
    base_path: Path
    base_data: dict
    seeds: int
    variants: tuple[Variant, ...]


def apply_overrides(data: dict, overrides: dict, path: Path, key_prefix: str = "") -> dict:
    """A deep copy of scenario ``data`` with each dotted key of ``overrides`` replaced.

    Raises
    ------
    GridError
        If a dotted key does not exist in the base scenario.
    """
    result = copy.deepcopy(data)
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        table = result
        for part in parents:
            table = table.get(part) if isinstance(table, dict) else None
        if not isinstance(table, dict) or leaf not in table:
            raise GridError(path, f"{key_prefix}{dotted}", "a key of the base scenario")
        table[leaf] = copy.deepcopy(value)
    return result


def _cell_hash(base_source: bytes, overrides: dict, matrices_hash: str) -> str:
    digest = hashlib.sha256(
        base_source + json.dumps(overrides, sort_keys=True).encode() + matrices_hash.encode()
    )
    return digest.hexdigest()[:16]


def _variant(path: Path, index: int, entry: Any, base_source: bytes, matrices_hash: str) -> Variant:
    key = f"variant[{index}]"
    if not isinstance(entry, dict) or set(entry) - {"name", "factor", "set"} or "name" not in entry:
        raise GridError(path, key, "a table with name, factor and set", entry)
    overrides = entry.get("set", {})
    if not isinstance(overrides, dict):
        raise GridError(path, f"{key}.set", "a table of dotted scenario keys", overrides)
    return Variant(
        str(entry["name"]),
        str(entry.get("factor", "other")),
        overrides,
        _cell_hash(base_source, overrides, matrices_hash),
    )


def load_grid(path: str | Path = DEFAULT_GRID_FILE) -> Grid:
    """Read a grid file and validate every variant's scenario (so nothing runs on bad input).

    Raises
    ------
    GridError, ScenarioError
    """
    path = Path(path)
    _, data = read_toml(path, GridError)
    unknown = set(data) - {"name", "base", "seeds", "variant"}
    if unknown or "base" not in data or "variant" not in data:
        raise GridError(path, ", ".join(sorted(unknown)) or "base/variant", "keys name, base, seeds, variant")
    seeds = data.get("seeds", 100)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise GridError(path, "seeds", "a positive integer", seeds)
    base_path = (path.parent / data["base"]).resolve()
    try:
        base_source = base_path.read_bytes()
    except OSError:
        raise GridError(path, "base", "an existing scenario file", str(base_path)) from None
    base_data = parse_toml(base_path, base_source, ScenarioError)
    matrices = load_matrices()
    variants = tuple(
        _variant(path, i, v, base_source, matrices.source_hash) for i, v in enumerate(data["variant"])
    )
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise GridError(path, "variant.name", "unique variant names", names)
    for i, variant in enumerate(variants):
        parse_scenario(
            apply_overrides(base_data, variant.overrides, path, f"variant[{i}].set."), base_path, matrices
        )
    return Grid(path, str(data.get("name", path.stem)), base_path, base_data, seeds, variants)


def variant_scenario(base_data: dict, base_path: str, variant: Variant):
    """The scenario of ``variant``: the base scenario's data with its overrides, parsed."""
    return parse_scenario(apply_overrides(base_data, variant.overrides, Path(base_path)), base_path)
