"""Load and validate a simulation scenario (``model/eha/scenarios/*.toml``) into frozen dataclasses.

Validation is strict and happens once, here: every later stage (trajectory, plant, simulation) trusts
the :class:`Scenario`. Each problem raises :class:`ScenarioError`, whose one-line message names the
file, the dotted key and what was expected. Mode names, the number of modes r and the sample time are
checked against the generated matrices, parameter names and the stroke against ``model/eha/eha.toml``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

import model
from model import mode_prior
from model.errors import read_toml
from smcimm.control.smc import MAX_Z_LIMIT
from smcimm.io import resources
from smcimm.io.matrices import EHAMatrices, load_matrices
from smcimm.sim.memory_estimate import memory_problem, run_bytes
from smcimm.sim.scenario_types import (
    SENSOR_FAULT_KINDS,
    ControllerSettings,
    FaultInterval,
    IMMSettings,
    ModellingError,
    PlantSettings,
    Scenario,
    ScenarioError,
    SensorFault,
    TimeGrid,
)
from smcimm.sim.trajectory import SHAPES, DesiredTrajectory, desired_trajectory

__all__ = [
    "DEFAULT_SCENARIO_FILE",
    "ScenarioError",
    "TimeGrid",
    "FaultInterval",
    "PlantSettings",
    "ModellingError",
    "ControllerSettings",
    "IMMSettings",
    "SensorFault",
    "Scenario",
    "fault_step",
    "load_scenario",
    "parse_scenario",
    "to_toml",
]

DEFAULT_SCENARIO_FILE = resources.scenarios_dir() / "paper.toml"
_PROBABILITY_TOLERANCE = 1e-9
_SECTIONS = ("name", "time", "trajectory", "faults", "plant", "modelling_error", "controller", "imm")
_COVARIANCES = ("process_noise_covariance", "measurement_noise_covariance")
#: Top-level keys a scenario may leave out: the base it extends, the faults of its sensors.
_OPTIONAL = ("extends", "sensor_faults")
_EXTENDS_DEPTH = 8
#: The keys of a sensor fault beside channel, kind, start and end, per kind.
_SENSOR_FAULT_KEYS = {
    "dropout": ("value",),
    "stuck": ("value",),
    "spike": ("amplitude", "period_s", "times_s"),
    "bias": ("offset",),
    "drift": ("rate_per_s",),
}


class _Reader:
    """Typed accessors that raise :class:`ScenarioError` naming ``self.path`` and the dotted key."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, expected: str, got: object = ...) -> ScenarioError:
        return ScenarioError(self.path, key, expected, got)

    def table(self, key: str, value: Any, keys: tuple[str, ...] | None) -> dict:
        if not isinstance(value, dict):
            raise self.fail(key, "a table", value)
        prefix = f"{key}." if key else ""
        for name in keys or ():
            if name not in value:
                raise self.fail(prefix + name, "a value (key is missing)")
        for name in value:
            if keys is not None and name not in keys:
                raise self.fail(prefix + name, f"no such key (allowed: {', '.join(keys)})")
        return value

    def number(self, key: str, value: Any, lower: float | None = None, strict: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, "a number", value)
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, "a finite number", value)
        if lower is not None and (value <= lower if strict else value < lower):
            raise self.fail(key, f"a number {'>' if strict else '>='} {lower:g}", value)
        return value

    def choice(self, key: str, value: Any, options: tuple[str, ...]) -> str:
        if value not in options:
            expected = f"one of {', '.join(repr(o) for o in options)}"
            close = difflib.get_close_matches(value, options, n=1) if isinstance(value, str) else []
            raise self.fail(key, expected + (f"; did you mean {close[0]!r}?" if close else ""), value)
        return value

    def array(self, key: str, value: Any, shape: tuple[int, ...], lower: float | None = None) -> np.ndarray:
        rows = value if len(shape) == 2 else [value]
        if (
            not isinstance(value, list)
            or len(value) != shape[0]
            or any(not isinstance(row, list) or len(row) != shape[-1] for row in rows)
        ):
            raise self.fail(key, f"an array of shape {shape}", value)
        if len(shape) == 1:
            result = [self.number(f"{key}[{i}]", v, lower) for i, v in enumerate(value)]
        else:
            result = [
                [self.number(f"{key}[{i}][{j}]", v, lower) for j, v in enumerate(row)]
                for i, row in enumerate(value)
            ]
        result = np.array(result, dtype=float)
        result.setflags(write=False)
        return result

    def covariance(self, key: str, value: Any) -> np.ndarray:
        matrix = self.array(key, value, (3, 3))
        if not np.array_equal(matrix, matrix.T):
            raise self.fail(key, "a symmetric matrix", value)
        if np.min(np.linalg.eigvalsh(matrix)) <= 0.0:
            raise self.fail(key, "a positive definite matrix", value)
        return matrix

    def state_or_desired(self, key: str, value: Any) -> np.ndarray | None:
        return None if value == "desired" else self.array(key, value, (3,))

    def probability_vector(self, key: str, value: Any, r: int) -> np.ndarray:
        vector = self.array(key, value, (r,), lower=0.0)
        if abs(vector.sum() - 1.0) > _PROBABILITY_TOLERANCE:
            raise self.fail(key, "entries summing to 1 (within 1e-9)", value)
        return vector


def _time(read: _Reader, data: Any, matrices: EHAMatrices) -> TimeGrid:
    data = read.table("time", data, ("sample_time_s", "steps"))
    sample_time = read.number("time.sample_time_s", data["sample_time_s"], 0.0, strict=True)
    if not math.isclose(sample_time, matrices.sample_time, rel_tol=1e-12):
        raise read.fail(
            "time.sample_time_s", f"the generated matrices' sample time {matrices.sample_time!r}", sample_time
        )
    steps = data["steps"]
    if isinstance(steps, bool) or not isinstance(steps, int) or steps <= 0:
        raise read.fail("time.steps", "a positive integer", steps)
    # before the trajectory check below allocates the horizon's arrays: one compiled run must fit
    problem = memory_problem(steps, run_bytes(steps, matrices.n_modes), "one compiled run")
    if problem:
        raise read.fail("time.steps", problem, steps)
    return TimeGrid(sample_time, steps)


def _trajectory(read: _Reader, data: Any, time: TimeGrid, stroke: float) -> DesiredTrajectory:
    data = read.table("trajectory", data, ("shape", "offset_m", "amplitude_m", "period_s"))
    if data["shape"] not in SHAPES:
        raise read.fail("trajectory.shape", f"one of {', '.join(SHAPES)}", data["shape"])
    trajectory = DesiredTrajectory(
        offset=read.number("trajectory.offset_m", data["offset_m"]),
        amplitude=read.number("trajectory.amplitude_m", data["amplitude_m"]),
        period=read.number("trajectory.period_s", data["period_s"], 0.0, strict=True),
        shape=data["shape"],
    )
    position = desired_trajectory(trajectory, time.sample_time, time.steps)[:, 0]
    if position.min() < 0.0 or position.max() > stroke:
        raise read.fail(
            "trajectory",
            f"a desired position within the stroke [0, {stroke:g}] m",
            f"[{position.min():g}, {position.max():g}] m",
        )
    return trajectory


def _faults(read: _Reader, data: Any, time: TimeGrid, mode_names: tuple[str, ...]) -> tuple:
    if not isinstance(data, list) or not data:
        raise read.fail("faults", "a non-empty list of {mode, start, end} tables", data)
    intervals, previous_end = [], 0.0
    for i, entry in enumerate(data):
        key = f"faults[{i}]"
        entry = read.table(key, entry, ("mode", "start", "end"))
        mode = entry["mode"]
        if mode not in mode_names:
            raise read.fail(f"{key}.mode", _fault_mode_expected(mode, mode_names), mode)
        start = read.number(f"{key}.start", entry["start"])
        end = read.number(f"{key}.end", entry["end"])
        if not math.isclose(start, previous_end, rel_tol=1e-12, abs_tol=1e-12):
            what = "0 (the schedule starts at t = 0)" if i == 0 else f"{previous_end!r} (contiguous)"
            raise read.fail(f"{key}.start", what, start)
        if end <= start:
            raise read.fail(f"{key}.end", f"a time after start = {start!r} s (ordered)", end)
        if end > time.horizon * (1 + 1e-12):
            raise read.fail(f"{key}.end", f"a time inside the horizon [0, {time.horizon!r}] s", end)
        intervals.append(FaultInterval(mode, mode_names.index(mode), start, end))
        previous_end = end
    if not math.isclose(previous_end, time.horizon, rel_tol=1e-12):
        raise read.fail(f"faults[{len(data) - 1}].end", f"the horizon end {time.horizon!r} s", previous_end)
    return tuple(intervals)


def _fault_mode_expected(name: Any, mode_names: tuple[str, ...]) -> str:
    """What a fault's mode expects: a mode of the generated matrices, and the one ``name`` is near, if any
    (the typo may be here or in the parameter file the matrices were generated from)."""
    text = f"a mode of the generated matrices ([modes] of the parameter file): {', '.join(mode_names)}"
    close = difflib.get_close_matches(name, mode_names, n=1) if isinstance(name, str) else []
    if close:
        text += f"; did you mean '{close[0]}'? (a typo here or in the parameter file's [modes.{close[0]}])"
    return text


def _plant(read: _Reader, data: Any) -> PlantSettings:
    data = read.table("plant", data, ("noise_scaling", *_COVARIANCES, "initial_state"))
    return PlantSettings(
        noise_scaling=read.choice("plant.noise_scaling", data["noise_scaling"], ("sample_time", "additive")),
        process_noise_covariance=read.covariance(
            "plant.process_noise_covariance", data["process_noise_covariance"]
        ),
        measurement_noise_covariance=read.covariance(
            "plant.measurement_noise_covariance", data["measurement_noise_covariance"]
        ),
        initial_state=read.state_or_desired("plant.initial_state", data["initial_state"]),
    )


def _modelling_error(read: _Reader, data: Any, parameter_names: tuple[str, ...]) -> ModellingError:
    data = read.table("modelling_error", data, ("where", "factors"))
    where = read.choice("modelling_error.where", data["where"], ("plant", "controller"))
    factors = read.table("modelling_error.factors", data["factors"], None)
    checked = {}
    for name, value in factors.items():
        read.choice(f"modelling_error.factors.{name}", name, parameter_names)
        checked[name] = read.number(f"modelling_error.factors.{name}", value, 0.0, strict=True)
    return ModellingError(where, MappingProxyType(checked))


def _controller(read: _Reader, data: Any) -> ControllerSettings:
    data = read.table("controller", data, ("input", "gain", "epsilon", "u_max_rad_s", "v_max", "z_limit"))
    z_limit = read.number("controller.z_limit", data["z_limit"], 0.0, strict=True)
    if z_limit > MAX_Z_LIMIT:
        raise read.fail("controller.z_limit", f"a bound in (0, {MAX_Z_LIMIT:g}]", z_limit)
    return ControllerSettings(
        input=read.choice("controller.input", data["input"], ("measurement", "estimate")),
        gain=read.choice("controller.gain", data["gain"], ("paper", "certified")),
        epsilon=read.number("controller.epsilon", data["epsilon"], 0.0, strict=True),
        u_max=read.number("controller.u_max_rad_s", data["u_max_rad_s"], 0.0, strict=True),
        v_max=read.array("controller.v_max", data["v_max"], (3,), lower=0.0),
        z_limit=z_limit,
    )


def _transition(read: _Reader, value: Any, mode_names: tuple[str, ...]) -> np.ndarray:
    """Pi from ``imm.transition``: ``{ stay = p }``, ``{ stay = { MODE = p, ... } }`` (sized from the
    plant's modes, :func:`model.mode_prior.stay_transition`) or an r x r array."""
    r = len(mode_names)
    if isinstance(value, dict):
        stays = mode_prior.stay_probabilities(read.fail, "imm.transition", value, mode_names)
        matrix = np.array(mode_prior.stay_transition(stays), dtype=float)
        matrix.setflags(write=False)
        rows = matrix.tolist()
    else:
        matrix = read.array("imm.transition", value, (r, r), lower=0.0)
        rows = value
    for i, row in enumerate(matrix):
        if abs(row.sum() - 1.0) > _PROBABILITY_TOLERANCE:
            raise read.fail(f"imm.transition[{i}]", "a row summing to 1 (within 1e-9)", rows[i])
    for j, column in enumerate(matrix.T):
        if column.sum() <= 0.0:
            raise read.fail(
                f"imm.transition[*][{j}]", "every mode reachable (column sum > 0)", column.tolist()
            )
    return matrix


def _mode_probabilities0(read: _Reader, value: Any, mode_names: tuple[str, ...]) -> np.ndarray:
    """mu_0 from ``imm.mode_probabilities0``: a mode name, ``"first mode"``, ``{ MODE = p, ... }`` (the
    others 0) or a list of r numbers; entries summing to 1."""
    key = "imm.mode_probabilities0"
    named = mode_prior.named_probabilities(read.fail, key, value, mode_names)
    if named is None:
        return read.probability_vector(key, value, len(mode_names))
    if abs(math.fsum(named) - 1.0) > _PROBABILITY_TOLERANCE:
        raise read.fail(key, "entries summing to 1 (within 1e-9)", value)
    mu0 = np.array(named, dtype=float)
    mu0.setflags(write=False)
    return mu0


def _imm(read: _Reader, data: Any, mode_names: tuple[str, ...]) -> IMMSettings:
    keys = (
        *_COVARIANCES,
        "transition",
        "mode_probabilities0",
        "initial_estimate",
        "initial_covariance",
        "mu_floor",
    )
    data = read.table("imm", data, keys)
    r = len(mode_names)
    transition = _transition(read, data["transition"], mode_names)
    mu0 = _mode_probabilities0(read, data["mode_probabilities0"], mode_names)
    if np.min(mu0 @ transition) <= 0.0:
        raise read.fail(
            "imm.mode_probabilities0",
            "every mode reachable from mu0 in one step (mu0 @ transition > 0)",
            data["mode_probabilities0"],
        )
    mu_floor = read.number("imm.mu_floor", data["mu_floor"], 0.0, strict=True)
    if mu_floor >= 1.0 / r:
        raise read.fail("imm.mu_floor", f"a number in (0, 1/r = {1.0 / r:g})", mu_floor)
    return IMMSettings(
        process_noise_covariance=read.covariance(
            "imm.process_noise_covariance", data["process_noise_covariance"]
        ),
        measurement_noise_covariance=read.covariance(
            "imm.measurement_noise_covariance", data["measurement_noise_covariance"]
        ),
        transition=transition,
        mode_probabilities0=mu0,
        initial_estimate=read.state_or_desired("imm.initial_estimate", data["initial_estimate"]),
        initial_covariance=read.covariance("imm.initial_covariance", data["initial_covariance"]),
        mu_floor=mu_floor,
    )


def _merged(base: dict, derived: Mapping[str, Any]) -> dict:
    """``base`` with ``derived``'s keys on top: a table merges key by key (at any depth), any other value
    (a list included: ``faults``, ``sensor_faults``) replaces the base's."""
    merged = dict(base)
    for key, value in derived.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = _merged(dict(merged[key]), value)
        else:
            merged[key] = value
    return merged


def _base_path(read: _Reader, name: Any) -> Path:
    """The file an ``extends`` names: a path relative to the extending file's folder (``.toml`` may be
    left out), else a bundled scenario of that name (``model/eha/scenarios``)."""
    if not isinstance(name, str) or not name:
        raise read.fail("extends", "the name or path of the scenario this one extends (a string)", name)
    candidates = [read.path.parent / name, read.path.parent / f"{name}.toml"]
    if "/" not in name:
        candidates.append(resources.scenarios_dir() / f"{name}.toml")
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise read.fail("extends", f"an existing scenario file (looked for {candidates[1]})", name)


def _extended(read: _Reader, data: dict, source: bytes, chain: tuple[Path, ...] = ()) -> tuple[dict, bytes]:
    """Resolve ``extends``: the base scenario's content with ``data``'s keys on top (:func:`_merged`), and
    the sources of the chain (this file's bytes, then each base's after a NUL byte: the provenance hash
    changes when a base does). A base may extend another (at most 8 deep, no cycle)."""
    if "extends" not in data:
        return data, source
    path = _base_path(read, data.pop("extends"))
    if path.resolve() in chain or len(chain) >= _EXTENDS_DEPTH:
        raise read.fail("extends", f"a chain of at most {_EXTENDS_DEPTH} bases without a cycle", str(path))
    base_source, base = read_toml(path, ScenarioError)
    base, base_source = _extended(_Reader(path), dict(base), base_source, (*chain, read.path.resolve()))
    return _merged(base, data), source + b"\0" + base_source


def fault_step(t: float, sample_time: float) -> int:
    """The first step k with t_k = k T >= t, t within 1e-9 steps of a step rounded to it: the rounding of
    the plant's fault schedule (``smcimm.sim.plant.mode_sequence``), so 0.5 s is step 5000."""
    steps = t / sample_time
    nearest = round(steps)
    return int(nearest) if abs(steps - nearest) <= 1e-9 * max(1.0, abs(steps)) else int(math.ceil(steps))


def _sensor_fault_parameters(read: _Reader, key: str, kind: str, entry: dict, limit: float) -> dict:
    """The kind's parameters of one sensor fault (fields of :class:`SensorFault`)."""
    if kind == "dropout":
        value = entry["value"]
        options = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}
        return {"value": options[read.choice(f"{key}.value", value, tuple(options))]}
    if kind == "stuck":
        value = entry["value"]
        if value == "last":
            return {"value": None}
        if isinstance(value, str):
            raise read.fail(f"{key}.value", '"last" (the last measured value) or a number', value)
        number = read.number(f"{key}.value", value)
        if abs(number) > limit:
            raise read.fail(
                f"{key}.value",
                f"a valid reading, |value| <= controller.z_limit = {limit:g} "
                '(an invalid one: kind = "dropout")',
                number,
            )
        return {"value": number}
    if kind in ("bias", "drift"):
        name, field = ("offset", "offset") if kind == "bias" else ("rate_per_s", "rate")
        number = read.number(f"{key}.{name}", entry[name])
        if number == 0.0:
            raise read.fail(f"{key}.{name}", "a non-zero number (a fault that changes the reading)", number)
        return {field: number}
    amplitude = read.number(f"{key}.amplitude", entry["amplitude"])
    if amplitude == 0.0:
        raise read.fail(f"{key}.amplitude", "a non-zero number (a fault that changes the reading)", amplitude)
    return {"amplitude": amplitude}


def _spike_times(read: _Reader, key: str, entry: dict, start: float, end: float) -> tuple[float, ...]:
    """The spikes' times: every ``period_s`` from ``start``, or the list ``times_s`` (increasing, in
    [start, end)); exactly one of the two keys."""
    given = [name for name in ("period_s", "times_s") if name in entry]
    if len(given) != 1:
        raise read.fail(key, "exactly one of period_s (a spike every period from start) and times_s", given)
    if given[0] == "period_s":
        period = read.number(f"{key}.period_s", entry["period_s"], 0.0, strict=True)
        count = math.ceil((end - start) / period - 1e-9)
        return tuple(start + j * period for j in range(max(count, 1)))
    times = entry["times_s"]
    if not isinstance(times, list) or not times:
        raise read.fail(f"{key}.times_s", "a non-empty list of times [s]", times)
    values = [read.number(f"{key}.times_s[{j}]", t) for j, t in enumerate(times)]
    for j, t in enumerate(values):
        if not start <= t < end or (j and t <= values[j - 1]):
            raise read.fail(
                f"{key}.times_s[{j}]", f"increasing times in [start, end) = [{start!r}, {end!r}) s", t
            )
    return tuple(values)


def _sensor_fault(read: _Reader, key: str, entry: Any, time: TimeGrid, channels: tuple, limit: float):
    """One ``[[sensor_faults]]`` table: channel, kind, [start, end) inside the horizon (at least one step)
    and the kind's parameters."""
    if not isinstance(entry, dict):
        raise read.fail(key, "a table {channel, kind, start, end, ...}", entry)
    if "kind" not in entry:
        raise read.fail(f"{key}.kind", f"a value (key is missing): one of {', '.join(SENSOR_FAULT_KINDS)}")
    kind = read.choice(f"{key}.kind", entry["kind"], SENSOR_FAULT_KINDS)
    optional = ("period_s", "times_s") if kind == "spike" else ()
    keys = ("channel", "kind", "start", "end", *_SENSOR_FAULT_KEYS[kind])
    read.table(key, {name: None for name in optional if name not in entry} | entry, keys)
    channel = read.choice(f"{key}.channel", entry["channel"], channels)
    start = read.number(f"{key}.start", entry["start"], 0.0)
    end = read.number(f"{key}.end", entry["end"])
    if end <= start:
        raise read.fail(f"{key}.end", f"a time after start = {start!r} s", end)
    if end > time.horizon * (1 + 1e-12):
        raise read.fail(f"{key}.end", f"a time inside the horizon [0, {time.horizon!r}] s", end)
    first, last = (fault_step(t, time.sample_time) for t in (start, end))
    if first >= min(last, time.steps):
        raise read.fail(
            key, f"an interval holding at least one step (T = {time.sample_time!r} s)", [start, end]
        )
    fields = _sensor_fault_parameters(read, key, kind, entry, limit)
    if kind == "stuck" and fields["value"] is None and first == 0:
        raise read.fail(
            f"{key}.start", 'a start after the first step (value = "last" needs a reading before it)', start
        )
    if kind == "spike":
        fields["spike_times"] = _spike_times(read, key, entry, start, end)
    return SensorFault(channel, channels.index(channel), kind, start, end, **fields)


def _sensor_faults(read: _Reader, data: Any, time: TimeGrid, channels: tuple, limit: float) -> tuple:
    """The ``[[sensor_faults]]`` array (none: an empty tuple); two faults of one channel must not overlap."""
    if not isinstance(data, list):
        raise read.fail("sensor_faults", "an array of tables ([[sensor_faults]])", data)
    faults = tuple(
        _sensor_fault(read, f"sensor_faults[{i}]", entry, time, channels, limit)
        for i, entry in enumerate(data)
    )
    for i, fault in enumerate(faults):
        for j, other in enumerate(faults[:i]):
            if other.channel == fault.channel and fault.start < other.end and other.start < fault.end:
                raise read.fail(
                    f"sensor_faults[{i}]",
                    f"no overlap with sensor_faults[{j}] on {fault.channel} "
                    f"([{other.start!r}, {other.end!r}) s)",
                    [fault.start, fault.end],
                )
    return faults


def parse_scenario(
    data: Mapping[str, Any],
    path: str | Path,
    matrices: EHAMatrices | None = None,
    parameters: model.ParameterSet | None = None,
    source: bytes = b"",
) -> Scenario:
    """Validate a scenario mapping (as read by ``tomllib``) into a :class:`Scenario`.

    Parameters
    ----------
    data : mapping
        The TOML content, keys as in ``model/eha/scenarios/paper.toml``; optionally ``extends`` (a base
        scenario whose content this one's keys override, table by table: a file next to ``path``, or a
        bundled scenario's name) and ``sensor_faults`` (an array of {channel, kind, start, end, ...}
        tables, ``model/eha/scenarios/sensor_dropout.toml`` and its siblings; :class:`SensorFault`).
    path : str or Path
        File named in error messages.
    matrices : EHAMatrices, optional
        Defaults to :func:`smcimm.io.matrices.load_matrices` ().
    parameters : model.ParameterSet, optional
        Defaults to :func:`model.load_parameters` ().
    source : bytes, optional
        The file's bytes, kept for provenance (followed by each extended base's, NUL-separated).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        On the first invalid key.
    """
    read = _Reader(Path(path))
    matrices = matrices if matrices is not None else load_matrices()
    parameters = parameters if parameters is not None else model.load_parameters()
    data, source = _extended(read, dict(data), source)
    data = read.table("", {"extends": None, "sensor_faults": []} | data, (*_SECTIONS, *_OPTIONAL))
    if not isinstance(data["name"], str) or not data["name"]:
        raise read.fail("name", "a non-empty string", data["name"])
    time = _time(read, data["time"], matrices)
    scenario = Scenario(
        name=data["name"],
        path=Path(path),
        source=source,
        time=time,
        trajectory=_trajectory(read, data["trajectory"], time, parameters.physical["stroke"]),
        faults=_faults(read, data["faults"], time, matrices.mode_names),
        plant=_plant(read, data["plant"]),
        modelling_error=_modelling_error(read, data["modelling_error"], tuple(parameters.physical)),
        controller=_controller(read, data["controller"]),
        imm=_imm(read, data["imm"], matrices.mode_names),
        matrices=matrices,
        parameters=parameters,
    )
    channels = tuple(state.name for state in matrices.states)
    faults = _sensor_faults(read, data["sensor_faults"], time, channels, scenario.controller.z_limit)
    return dataclasses.replace(scenario, sensor_faults=faults) if faults else scenario


def load_scenario(
    path: str | Path = DEFAULT_SCENARIO_FILE,
    matrices: EHAMatrices | None = None,
    parameters: model.ParameterSet | None = None,
) -> Scenario:
    """Read and validate a scenario TOML file (see :func:`parse_scenario`).

    Raises
    ------
    ScenarioError
        If the file is unreadable, not TOML, or any key is invalid.
    """
    source, data = read_toml(path, ScenarioError)
    return parse_scenario(data, path, matrices, parameters, source)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return (
            repr(value)
            if math.isfinite(value)
            else ("nan" if value != value else ("inf" if value > 0 else "-inf"))
        )
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f'"{k}" = {_toml_value(v)}' for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def to_toml(data: Mapping[str, Any]) -> str:
    """Serialise a raw scenario mapping (as from ``tomllib``) back to TOML, for derived scenario files.

    Top-level tables become ``[section]`` headers, everything else inline values; comments are lost.
    """
    lines = [f'"{k}" = {_toml_value(v)}' for k, v in data.items() if not isinstance(v, Mapping)]
    for key, table in data.items():
        if isinstance(table, Mapping):
            lines.append(f'\n["{key}"]')
            lines.extend(f'"{k}" = {_toml_value(v)}' for k, v in table.items())
    return "\n".join(lines) + "\n"
