"""Load and validate the EHA parameter file (``model/eha/eha.toml``).

Validation is strict: a missing or unknown key, a wrong unit, a non-numeric or non-finite value, a
non-positive physical parameter, a non-positive fault multiplier, a mode name that is not an identifier,
a reference to a mode the file does not define or a malformed plausible range raises
:class:`ParameterError`, whose one-line message names the file, the key and what was expected. A value
outside its plausible range (a parameter's ``plausible = [low, high]``) is allowed:
:meth:`ParameterSet.out_of_range` lists it for the generator to warn about.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from model.errors import ParameterError, read_toml
from model.measurement import Measurement, parse_measurement

__all__ = [
    "DEFAULT_PARAMETER_FILE",
    "PHYSICAL_SCHEMA",
    "STATE_UNITS",
    "INPUT_UNIT",
    "OutOfRange",
    "Variable",
    "ParameterSet",
    "load_parameters",
]

DEFAULT_PARAMETER_FILE = Path(__file__).resolve().parent / "eha" / "eha.toml"

#: name -> (unit string, lower bound kind). "positive": > 0; "non-negative": >= 0.
PHYSICAL_SCHEMA: Mapping[str, tuple[str, str]] = MappingProxyType(
    {
        "A": ("m^2", "positive"),
        "Dp": ("m^3/rad", "positive"),
        "M": ("kg", "positive"),
        "V0": ("m^3", "positive"),
        "stroke": ("m", "positive"),
        "beta_e": ("Pa", "positive"),
        "B": ("N s/m", "non-negative"),
        "B0": ("N s/m", "non-negative"),
        "B2": ("N s/m", "non-negative"),
        "L": ("N m/s", "non-negative"),
    }
)
#: SI units of the state x1, x2, x3 and of the input u that the equations (5.1)-(5.3) are written in
#: (``model/eha/equations.py``); the ``[states]`` and ``[input]`` tables must declare these.
STATE_UNITS = ("m", "m/s", "m/s^2")
INPUT_UNIT = "rad/s"
_TOP_KEYS = (
    "sample_time",
    "states",
    "input",
    "parameters",
    "modes",
    "linearisation",
    "controller",
    "bounds",
)
#: Optional top-level tables: ``[measurement]`` (absent: every state measured, H = I).
_OPTIONAL_KEYS = ("measurement",)
#: A mode name: it names the mode in the generated C and JSON and in the scenarios' fault schedules.
_MODE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_BOUND_RULES = ("mode_deviation", "max_deviation")


@dataclass(frozen=True)
class OutOfRange:
    """A physical parameter outside the plausible range its file declares (its ``plausible``).

    Attributes
    ----------
    name : str
        Key of ``[parameters]``.
    value : float
        Its value, in ``unit``.
    unit : str
        Its unit (:data:`PHYSICAL_SCHEMA`).
    low, high : float
        The range ``[low, high]``, in ``unit``.
    """

    name: str
    value: float
    unit: str
    low: float
    high: float


@dataclass(frozen=True)
class Variable:
    """A state or the input of the model: its name (the key of metrics and figures), SI unit and
    description, as ``model/eha/eha.toml`` declares them."""

    name: str
    unit: str
    description: str


@dataclass(frozen=True)
class ParameterSet:
    """A validated parameter file.

    Attributes
    ----------
    path : Path
        The file it came from.
    source : bytes
        The file's bytes (hashed into the generated files' banners).
    sample_time : float
        T [s].
    states : tuple of 3 Variable
        x1, x2, x3 in state order (``[states]``; units :data:`STATE_UNITS`).
    input : Variable
        u (``[input]``; unit :data:`INPUT_UNIT`).
    physical : Mapping[str, float]
        Table 1 values in SI units.
    modes : tuple of (str, Mapping[str, float])
        Fault modes in file order, name -> parameter multipliers; the first is the nominal model (the
        values a mode sets are in ``mode_values``).
    operating_point : tuple of 3 floats
        Linearisation point [m, m/s, m/s^2], velocity non-zero.
    sliding_surface : tuple of 3 floats or None
        C of (2.3)/(5.8) as written (``[controller] sliding_surface``); None when the file gives
        ``sliding_poles_rad_s`` instead and the generator designs C (``codegen.design.surface``).
    bound_rule, bound_mode, bound_factor : str, str or None, float
        The F_tilde_max rule (see ``model/eha/eha.toml``).
    ranges : Mapping[str, tuple of 2 floats]
        Plausible range ``(low, high)`` of the physical parameters that declare one (``plausible``), in
        their units.
    sliding_poles : tuple of n - 1 complex or float, or None
        The desired continuous-time poles of the sliding dynamics [rad/s]
        (``[controller] sliding_poles_rad_s``; a table ``{re, im}`` gives the pair re +- j im), or None
        when C is given.
    mode_values : Mapping[str, Mapping[str, float]]
        Per mode that sets any, the parameter values it sets (``B2 = { value = ..., unit = ... }`` in
        its table), in SI units; they replace the value, where a multiplier scales it.
    measurement : Measurement
        z = H x + v (``[measurement]``, :mod:`model.measurement`); every state when the table is
        absent (H = I, the EHA's).
    """

    path: Path
    source: bytes
    sample_time: float
    states: tuple[Variable, Variable, Variable]
    input: Variable
    physical: Mapping[str, float]
    modes: tuple[tuple[str, Mapping[str, float]], ...]
    operating_point: tuple[float, float, float]
    sliding_surface: tuple[float, float, float] | None
    bound_rule: str
    bound_mode: str | None
    bound_factor: float
    ranges: Mapping[str, tuple[float, float]] = field(default_factory=lambda: MappingProxyType({}))
    sliding_poles: tuple[complex | float, ...] | None = None
    mode_values: Mapping[str, Mapping[str, float]] = field(default_factory=lambda: MappingProxyType({}))
    measurement: Measurement | None = None

    def out_of_range(self) -> tuple[OutOfRange, ...]:
        """The physical parameters outside their plausible range, in :data:`PHYSICAL_SCHEMA` order."""
        return tuple(
            OutOfRange(name, self.physical[name], PHYSICAL_SCHEMA[name][0], low, high)
            for name, (low, high) in self.ranges.items()
            if not low <= self.physical[name] <= high
        )

    @property
    def mode_names(self) -> tuple[str, ...]:
        """Mode names in file order."""
        return tuple(name for name, _ in self.modes)

    def mode_parameters(self, mode: str) -> dict[str, float]:
        """Physical parameters of ``mode`` (multipliers applied, values it sets in place) plus ``T`` [s]."""
        multipliers = dict(self.modes)[mode]
        values = {k: v * multipliers.get(k, 1.0) for k, v in self.physical.items()}
        values.update(self.mode_values.get(mode, {}))
        values["T"] = self.sample_time
        return values


def _number(path: Path, key: str, value: Any, kind: str = "any") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(path, key, "a number", value)
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(path, key, "a finite number", value)
    if kind == "positive" and value <= 0:
        raise ParameterError(path, key, "a positive number", value)
    if kind == "non-negative" and value < 0:
        raise ParameterError(path, key, "a non-negative number", value)
    return value


def _table(path: Path, key: str, value: Any, allowed: tuple[str, ...] | None, required=()) -> dict:
    if not isinstance(value, dict):
        raise ParameterError(path, key, "a table", value)
    for name in required:
        if name not in value:
            raise ParameterError(path, f"{key}.{name}" if key else name, "a value (key is missing)")
    if allowed is not None:
        for name in value:
            if name not in allowed:
                raise ParameterError(
                    path, f"{key}.{name}" if key else name, f"no such key (allowed: {', '.join(allowed)})"
                )
    return value


def _quantity(path: Path, key: str, entry: Any, unit: str, kind: str, extra: tuple[str, ...] = ()) -> float:
    entry = _table(path, key, entry, ("value", "unit", *extra, "description"), ("value", "unit"))
    if entry["unit"] != unit:
        raise ParameterError(path, f"{key}.unit", f"unit {unit!r}", entry["unit"])
    return _number(path, f"{key}.value", entry["value"], kind)


def _plausible(path: Path, name: str, entry: dict) -> tuple[float, float] | None:
    """The range ``plausible = [low, high]`` of parameter ``name`` (0 <= low < high, in its unit), or None
    if it declares none."""
    if "plausible" not in entry:
        return None  # no range declared: the value is not checked
    key, value = f"parameters.{name}.plausible", entry["plausible"]
    expected = f"a range [low, high] in {PHYSICAL_SCHEMA[name][0]} with 0 <= low < high"
    if not isinstance(value, list) or len(value) != 2:
        raise ParameterError(path, key, expected, value)
    low, high = (_number(path, f"{key}[{i}]", v, "non-negative") for i, v in enumerate(value))
    if not low < high:
        raise ParameterError(path, key, expected, value)
    return low, high


def _vector(path: Path, key: str, value: Any, states: tuple[Variable, ...]) -> tuple[float, ...]:
    """A list of one number per state (``[states]`` fixes the size)."""
    if not isinstance(value, list) or len(value) != len(states):
        names = ", ".join(f"{v.name} {v.unit}" for v in states)
        expected = f"a list of {len(states)} numbers, one per state of [states] ({names})"
        raise ParameterError(path, key, expected, value)
    return tuple(_number(path, f"{key}[{i}]", v) for i, v in enumerate(value))


def _modes(
    path: Path, modes: Any
) -> tuple[tuple[tuple[str, Mapping[str, float]], ...], Mapping[str, Mapping[str, float]]]:
    """``[modes]``: per mode, the multipliers (``B = 2.0``: a positive number) and the values
    (``B2 = { value = 40.0, unit = "N s/m" }``: in the parameter's unit, bounded like it) it sets, a
    parameter either multiplied or set, not both (TOML allows one entry per key)."""
    modes = _table(path, "modes", modes, None)
    if not modes:
        raise ParameterError(path, "modes", "at least one mode (the first is nominal)")
    result, values = [], {}
    for name, entries in modes.items():
        if not _MODE_NAME.fullmatch(name):
            raise ParameterError(
                path, f"modes.{name}", "a mode name of letters, digits and '_', not starting with a digit"
            )
        entries = _table(path, f"modes.{name}", entries, tuple(PHYSICAL_SCHEMA))
        multipliers, set_values = {}, {}
        for k, v in entries.items():
            key = f"modes.{name}.{k}"
            if isinstance(v, dict):
                set_values[k] = _quantity(path, key, v, *PHYSICAL_SCHEMA[k])
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    unit = PHYSICAL_SCHEMA[k][0]
                    expected = f"a multiplier (a positive number) or a value {{ value, unit = {unit!r} }}"
                    raise ParameterError(path, key, expected, v)
                multipliers[k] = _number(path, key, v, "positive")
        result.append((name, MappingProxyType(multipliers)))
        if set_values:
            values[name] = MappingProxyType(set_values)
    return tuple(result), MappingProxyType(values)


def _variables(path: Path, key: str, value: Any, units: tuple[str, ...]) -> tuple[Variable, ...]:
    """The ``[states]`` or ``[input]`` table: ``name = {unit, description}`` in order, with ``units``."""
    table = _table(path, key, value, None)
    if len(table) != len(units):
        raise ParameterError(path, key, f"{len(units)} entries (name = {{unit, description}})", list(table))
    variables = []
    for (name, entry), unit in zip(table.items(), units):
        entry = _table(path, f"{key}.{name}", entry, ("unit", "description"), ("unit", "description"))
        if entry["unit"] != unit:
            raise ParameterError(path, f"{key}.{name}.unit", f"unit {unit!r}", entry["unit"])
        if not isinstance(entry["description"], str):
            raise ParameterError(path, f"{key}.{name}.description", "a string", entry["description"])
        variables.append(Variable(name, unit, entry["description"]))
    return tuple(variables)


def _surface(
    path: Path, controller: Any, states: tuple[Variable, ...], sample_time: float
) -> tuple[tuple[float, ...] | None, tuple[complex | float, ...] | None]:
    """``[controller]``: the sliding surface C (n numbers) or the n - 1 desired continuous-time poles
    of the sliding dynamics [rad/s], exactly one of the two. A pole must be stable in continuous time
    (negative real part) and in the forward-Euler discretisation (|1 + T p| < 1), where the sliding
    dynamics of the discrete model have their eigenvalues (``codegen.design.surface``)."""
    n = len(states)
    keys = ("sliding_surface", "sliding_poles_rad_s")
    controller = _table(path, "controller", controller, keys)
    given = [k for k in keys if k in controller]
    if len(given) != 1:
        raise ParameterError(
            path,
            "controller",
            f"exactly one of sliding_surface ({n} numbers: C) or sliding_poles_rad_s ({n - 1} poles of the "
            "sliding dynamics)",
            given,
        )
    if given[0] == "sliding_surface":
        return _vector(path, "controller.sliding_surface", controller["sliding_surface"], states), None
    key, value = "controller.sliding_poles_rad_s", controller["sliding_poles_rad_s"]
    expected = f"a list of {n - 1} poles [rad/s] (numbers, or {{re, im}} for the pair re +- j im)"
    if not isinstance(value, list):
        raise ParameterError(path, key, expected, value)
    poles: list[complex | float] = []
    for i, entry in enumerate(value):
        if isinstance(entry, dict):
            entry = _table(path, f"{key}[{i}]", entry, ("re", "im"), ("re", "im"))
            re_, im = (_number(path, f"{key}[{i}].{k}", entry[k]) for k in ("re", "im"))
            if im == 0.0:
                raise ParameterError(path, f"{key}[{i}].im", "a non-zero imaginary part (or a number)", im)
            poles += [complex(re_, abs(im)), complex(re_, -abs(im))]
        else:
            poles.append(_number(path, f"{key}[{i}]", entry))
        for pole in poles[-2:] if isinstance(entry, dict) else poles[-1:]:
            if not pole.real < 0.0:
                raise ParameterError(path, f"{key}[{i}]", "a stable pole (negative real part, rad/s)", entry)
            if not abs(1.0 + sample_time * pole) < 1.0:
                raise ParameterError(
                    path,
                    f"{key}[{i}]",
                    f"a pole whose forward-Euler image 1 + T p lies inside the unit circle (T = "
                    f"{sample_time:g} s: |1 + T p| = {abs(1.0 + sample_time * pole):.6g}; p faster than "
                    f"{2.0 / sample_time:g} rad/s is not)",
                    entry,
                )
    if len(poles) != n - 1:
        raise ParameterError(path, key, expected + f" ({len(poles)} given)", value)
    return None, tuple(poles)


def _bounds(path: Path, bounds: Any, mode_names: tuple[str, ...]) -> tuple[str, str | None, float]:
    bounds = _table(path, "bounds", bounds, ("rule", "mode", "factor"), ("rule", "factor"))
    rule = bounds["rule"]
    if rule not in _BOUND_RULES:
        raise ParameterError(path, "bounds.rule", f"one of {', '.join(_BOUND_RULES)}", rule)
    factor = _number(path, "bounds.factor", bounds["factor"], "positive")
    mode = bounds.get("mode")
    if rule == "mode_deviation" and mode not in mode_names[1:]:
        raise ParameterError(path, "bounds.mode", _mode_expected(mode, mode_names), mode)
    if rule == "max_deviation" and mode is not None:
        raise ParameterError(path, "bounds.mode", "no mode with rule 'max_deviation'", mode)
    return rule, mode, factor


def _mode_expected(name: Any, mode_names: tuple[str, ...]) -> str:
    """What ``bounds.mode`` expects: a non-nominal mode of [modes], and the one ``name`` is near, if any
    (the typo may be in the reference or in that mode's table)."""
    text = f"a non-nominal mode (not the first) of [modes]: {', '.join(mode_names[1:]) or 'none defined'}"
    if name == mode_names[0]:
        return text + f"; '{name}' is the nominal mode"
    close = difflib.get_close_matches(name, mode_names[1:], n=1) if isinstance(name, str) else []
    if close:
        text += f"; did you mean '{close[0]}'? (a typo here or in the table [modes.{close[0]}])"
    return text


def load_parameters(path: str | Path = DEFAULT_PARAMETER_FILE) -> ParameterSet:
    """Read and validate an EHA parameter file.

    Parameters
    ----------
    path : str or Path
        TOML file in the format of ``model/eha/eha.toml``.

    Returns
    -------
    ParameterSet

    Raises
    ------
    ParameterError
        On any invalid content (one-line message naming file, key and expectation).
    """
    path = Path(path)
    source, data = read_toml(path, ParameterError)
    _table(path, "", data, _TOP_KEYS + _OPTIONAL_KEYS, _TOP_KEYS)
    sample_time = _quantity(path, "sample_time", data["sample_time"], "s", "positive")
    states = _variables(path, "states", data["states"], STATE_UNITS)
    (input_,) = _variables(path, "input", data["input"], (INPUT_UNIT,))
    params = _table(path, "parameters", data["parameters"], tuple(PHYSICAL_SCHEMA), tuple(PHYSICAL_SCHEMA))
    physical = {
        k: _quantity(path, f"parameters.{k}", params[k], *PHYSICAL_SCHEMA[k], ("plausible",))
        for k in PHYSICAL_SCHEMA
    }
    ranges = {k: r for k in PHYSICAL_SCHEMA if (r := _plausible(path, k, params[k])) is not None}
    modes, mode_values = _modes(path, data["modes"])
    lin = _table(path, "linearisation", data["linearisation"], ("operating_point",), ("operating_point",))
    point = _vector(path, "linearisation.operating_point", lin["operating_point"], states)
    if point[1] == 0.0:
        raise ParameterError(
            path,
            "linearisation.operating_point[1]",
            "a non-zero velocity (sign(x2) is not differentiable at 0)",
            point[1],
        )
    surface, poles = _surface(path, data["controller"], states, sample_time)
    rule, mode, factor = _bounds(path, data["bounds"], tuple(n for n, _ in modes))
    return ParameterSet(
        path,
        source,
        sample_time,
        states,
        input_,
        MappingProxyType(physical),
        modes,
        point,
        surface,
        rule,
        mode,
        factor,
        MappingProxyType(ranges),
        poles,
        mode_values,
        parse_measurement(path, data.get("measurement"), states),
    )
