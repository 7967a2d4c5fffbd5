"""The plant's measurement ``z_k = H x_k + v_k``: the ``[measurement]`` table of the plant's TOML.

Two forms, names and units with each:

- ``measured = ["position", ...]``: the states measured, in the order the sensors deliver them; H is
  the rows of the identity that pick them, each output named and in the unit of its state;
- ``H = [[...], ...]`` (m x n) with ``names = [...]`` and ``units = [...]`` (m each): any linear
  combination of the states, in the units the file declares.

H must have 1 <= m <= n rows of full row rank (no sensor a combination of the others). Without the
table every state is measured (H = I), the EHA's case. Whether (F_i, H) is observable in every mode is
the generator's check (``codegen.design.linearise``), where F is known.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.errors import ParameterError

__all__ = ["Measurement", "full_state_measurement", "parse_measurement"]


@dataclass(frozen=True)
class Measurement:
    """z = H x + v.

    Attributes
    ----------
    H : tuple of m tuples of n floats
        The measurement matrix.
    names : tuple of m str
        Each output's name.
    units : tuple of m str
        Each output's unit.
    """

    H: tuple[tuple[float, ...], ...]
    names: tuple[str, ...]
    units: tuple[str, ...]

    @property
    def size(self) -> int:
        """m, the number of outputs."""
        return len(self.H)


def full_state_measurement(states: Sequence[Any]) -> Measurement:
    """H = I: every state measured, named and in the unit of its state (``states`` have ``name`` and
    ``unit``)."""
    n = len(states)
    identity = tuple(tuple(1.0 if i == j else 0.0 for j in range(n)) for i in range(n))
    return Measurement(identity, tuple(s.name for s in states), tuple(s.unit for s in states))


def _strings(path: Path, key: str, value: Any, m: int) -> tuple[str, ...]:
    if not isinstance(value, list) or len(value) != m or not all(isinstance(v, str) and v for v in value):
        raise ParameterError(path, key, f"a list of {m} non-empty strings, one per row of H", value)
    return tuple(value)


def parse_measurement(path: Path, value: Any, states: Sequence[Any]) -> Measurement:
    """The ``[measurement]`` table (None: absent, every state measured).

    Parameters
    ----------
    path : Path
        The plant's TOML, named in errors.
    value : dict or None
        The table as parsed.
    states : sequence of Variable
        The plant's states (n), in order.

    Raises
    ------
    ParameterError
        One line naming the file, the key and what was expected: unknown keys, both or neither form,
        unknown or repeated state names, H not m x n with 1 <= m <= n, non-finite entries, H not of full
        row rank, names or units not one per row.
    """
    if value is None:
        return full_state_measurement(states)
    n, state_names = len(states), [s.name for s in states]
    if not isinstance(value, dict):
        raise ParameterError(path, "measurement", "a table", value)
    for key in value:
        if key not in ("measured", "H", "names", "units"):
            raise ParameterError(
                path, f"measurement.{key}", "no such key (allowed: measured, H, names, units)"
            )
    if ("measured" in value) == ("H" in value):
        raise ParameterError(
            path, "measurement", "exactly one of measured (state names) or H (an m x n matrix)", sorted(value)
        )
    if "measured" in value:
        measured = value["measured"]
        if set(value) != {"measured"}:
            raise ParameterError(
                path, "measurement", "names and units only with H (measured states keep theirs)"
            )
        if not isinstance(measured, list) or not 1 <= len(measured) <= n:
            raise ParameterError(path, "measurement.measured", f"a list of 1 to {n} state names", measured)
        for i, name in enumerate(measured):
            if name not in state_names:
                close = difflib.get_close_matches(name, state_names, n=1) if isinstance(name, str) else []
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ParameterError(
                    path,
                    f"measurement.measured[{i}]",
                    f"a state of [states]: {', '.join(state_names)}{hint}",
                    name,
                )
            if name in measured[:i]:
                raise ParameterError(path, f"measurement.measured[{i}]", "each state measured once", name)
        rows = tuple(tuple(1.0 if s == name else 0.0 for s in state_names) for name in measured)
        units = tuple(states[state_names.index(name)].unit for name in measured)
        return Measurement(rows, tuple(measured), units)
    H = value["H"]
    expected = f"an m x {n} matrix (1 <= m <= {n} rows of {n} numbers, one column per state)"
    if (
        not isinstance(H, list)
        or not 1 <= len(H) <= n
        or any(not isinstance(row, list) or len(row) != n for row in H)
    ):
        raise ParameterError(path, "measurement.H", expected, H)
    rows = []
    for i, row in enumerate(H):
        for j, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(path, f"measurement.H[{i}][{j}]", "a finite number", v)
        rows.append(tuple(float(v) for v in row))
    matrix = np.array(rows)
    rank = int(np.linalg.matrix_rank(matrix))
    if rank < len(rows):
        raise ParameterError(
            path,
            "measurement.H",
            f"full row rank (rank {rank} < {len(rows)} rows: a sensor repeats others)",
            H,
        )
    m = len(rows)
    for key in ("names", "units"):
        if key not in value:
            raise ParameterError(path, f"measurement.{key}", f"a value with H (key is missing): {m} strings")
    return Measurement(
        tuple(rows),
        _strings(path, "measurement.names", value["names"], m),
        _strings(path, "measurement.units", value["units"], m),
    )
