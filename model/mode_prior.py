"""The IMM's prior over the plant's fault modes, sized from the modes: the Markov transition matrix and
the initial mode probabilities, as a scenario file's ``[imm]`` writes them.

One source for the runtime (``smcimm.sim.scenario``) and the generator's default tuning
(``codegen.design.tuning``), so the matrix the simulation uses and the one ``*_default_tuning`` in
the generated C assigns are the same numbers. Adding a fault mode to the plant's TOML then needs no edit
of a scenario that writes its prior in these forms.

Transition (``imm.transition``), rows = FROM mode, ``Pi[i][j] = P(mode j at k+1 | mode i at k)``:

- ``{ stay = p }``: p on the diagonal of every row, ``(1 - p) / (r - 1)`` elsewhere;
- ``{ stay = { normal = p0, friction = p1, ... } }``: one stay probability per mode (every mode named),
  row i holding ``p_i`` on its diagonal and ``(1 - p_i) / (r - 1)`` elsewhere;
- an r x r array written out (checked by the caller).

With one mode the matrix is ``[[1.0]]`` whatever p. The off-diagonal entries are computed exactly from
the decimal number as written (``0.999``, not the binary double nearest it) and rounded once, so
``stay = 0.999`` with three modes gives 0.0005 exactly, the value a written-out matrix holds: the two
forms give the same bits.

Initial mode probabilities (``imm.mode_probabilities0``):

- a mode name (``"normal"``): probability 1 in that mode; ``"first mode"``: in the nominal (first) mode;
- ``{ normal = 0.9, friction = 0.1 }``: the modes named, the others 0;
- a list of r numbers (checked by the caller).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping, Sequence
from fractions import Fraction
from typing import Any

__all__ = ["FIRST_MODE", "Fail", "stay_probabilities", "stay_transition", "named_probabilities"]

#: The ``mode_probabilities0`` spelling of "probability 1 in the nominal (first) mode".
FIRST_MODE = "first mode"

#: ``fail(key, expected, got)`` returns the caller's one-line error (its file named), to be raised.
Fail = Callable[..., Exception]


def _probability(fail: Fail, key: str, value: Any, lower_open: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise fail(key, "a finite number", value)
    value = float(value)
    if (value <= 0.0 if lower_open else value < 0.0) or value > 1.0:
        raise fail(key, f"a probability in {'(0' if lower_open else '[0'}, 1]", value)
    return value


def _mode_key(fail: Fail, key: str, name: str, mode_names: Sequence[str]) -> int:
    if name in mode_names:
        return list(mode_names).index(name)
    expected = f"a mode of the plant ([modes] of the parameter file): {', '.join(mode_names)}"
    close = difflib.get_close_matches(name, mode_names, n=1)
    raise fail(key, expected + (f"; did you mean '{close[0]}'?" if close else ""), name)


def stay_probabilities(fail: Fail, key: str, value: Any, mode_names: Sequence[str]) -> tuple[float, ...]:
    """The stay probability of each mode from ``{ stay = p }`` or ``{ stay = { NAME = p, ... } }``.

    Parameters
    ----------
    fail : callable
        ``fail(key, expected, got)`` -> the exception to raise.
    key : str
        Dotted key of the transition, e.g. ``"imm.transition"``.
    value : mapping
        The table ``{ stay = ... }``.
    mode_names : sequence of str
        The plant's modes in order (r entries).

    Returns
    -------
    tuple of r floats
        p_i in (0, 1], in mode order.
    """
    if not isinstance(value, Mapping):
        raise fail(key, "{ stay = p } or { stay = { MODE = p, ... } }", value)
    for name in value:
        if name != "stay":
            raise fail(f"{key}.{name}", "no such key (allowed: stay)")
    if "stay" not in value:
        raise fail(f"{key}.stay", "a value (key is missing)")
    stay = value["stay"]
    if not isinstance(stay, Mapping):
        return (_probability(fail, f"{key}.stay", stay, lower_open=True),) * len(mode_names)
    for name, p in stay.items():
        _mode_key(fail, f"{key}.stay.{name}", name, mode_names)
        _probability(fail, f"{key}.stay.{name}", p, lower_open=True)
    missing = [name for name in mode_names if name not in stay]
    if missing:
        raise fail(f"{key}.stay.{missing[0]}", "a stay probability for every mode (key is missing)")
    return tuple(float(stay[name]) for name in mode_names)


def stay_transition(stays: Sequence[float]) -> list[list[float]]:
    """The r x r transition of the stay probabilities ``stays`` (r = its length).

    Row i is ``stays[i]`` on the diagonal and ``(1 - stays[i]) / (r - 1)`` elsewhere, computed from the
    shortest decimal that reads back as ``stays[i]`` (what a TOML file wrote) and rounded once to the
    nearest double; ``[[1.0]]`` for r = 1 (the one mode always stays).

    Returns
    -------
    list of r lists of r floats
    """
    r = len(stays)
    if r == 1:
        return [[1.0]]
    others = [float((1 - Fraction(repr(p))) / (r - 1)) for p in stays]
    return [[stays[i] if i == j else others[i] for j in range(r)] for i in range(r)]


def named_probabilities(fail: Fail, key: str, value: Any, mode_names: Sequence[str]) -> list[float] | None:
    """The initial mode probabilities from a mode name, ``"first mode"`` or ``{ NAME = p, ... }``; None
    when ``value`` is none of these (a list of r numbers, which the caller checks).

    Returns
    -------
    list of r floats or None
        Entries in [0, 1]; a table's are not yet checked to sum to 1 (the caller checks that).
    """
    r = len(mode_names)
    if value == FIRST_MODE:
        return [1.0 if i == 0 else 0.0 for i in range(r)]
    if isinstance(value, str):
        index = _mode_key(fail, key, value, mode_names)
        return [1.0 if i == index else 0.0 for i in range(r)]
    if isinstance(value, Mapping):
        probabilities = [0.0] * r
        for name, p in value.items():
            probabilities[_mode_key(fail, f"{key}.{name}", name, mode_names)] = _probability(
                fail, f"{key}.{name}", p, lower_open=False
            )
        return probabilities
    return None
