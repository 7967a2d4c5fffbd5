"""The manifest of a generated tree (``smcimm_manifest.json``, written by ``python -m codegen``).

It tells the runtime everything it needs to drive the compiled C without importing the generator:
mode names, the plant's measurement H and sliding surface C (with C's design record when it was designed
from poles), the tuning and closed-loop state layouts, the rollouts' per-step outputs, entry points and
chunk lengths, the limits the C enforces, the default tuning, the library's source files, and the
digest of every generator input. :func:`check_current` compares those digests with the files now
present (model/, codegen/, the parameter and scenario files, the casadi and sympy versions): a tree
generated from other sources is stale and is never compiled.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from smcimm.io import resources
from smcimm.io.matrices import MatricesError

__all__ = [
    "MANIFEST_FILE",
    "ManifestError",
    "StaleGeneratedError",
    "Manifest",
    "MeasurementRecord",
    "SurfaceDesignRecord",
    "SlidingSurfaceRecord",
    "load_manifest",
    "stale_inputs",
    "check_current",
]

MANIFEST_FILE = "smcimm_manifest.json"
_FORMAT = 1
_REGENERATE = "run `python -m codegen` to regenerate it"


class ManifestError(MatricesError):
    """The manifest is missing or malformed (one line: the file and what was expected)."""


class StaleGeneratedError(ManifestError):
    """The generated tree was generated from other sources than the current ones."""


def _slices(layout: Mapping[str, Any]) -> dict[str, slice]:
    return {name: slice(int(start), int(stop)) for name, (start, stop) in layout.items()}


@dataclass(frozen=True)
class MeasurementRecord:
    """The measurement z = H x + v the C was generated for.

    Attributes
    ----------
    H : tuple of m tuples of n floats
        The measurement matrix (the identity when every state is measured).
    names : tuple of m str
        Each output's name.
    units : tuple of m str
        Each output's unit.
    """

    H: tuple[tuple[float, ...], ...]
    names: tuple[str, ...]
    units: tuple[str, ...]


@dataclass(frozen=True)
class SurfaceDesignRecord:
    """How a designed sliding surface was computed (the plant's TOML gave poles, not C).

    Attributes
    ----------
    poles_rad_s : tuple of complex
        The requested continuous-time poles of the sliding dynamics [rad/s] (n - 1 of them).
    discrete_poles : tuple of complex
        Their forward-Euler images 1 + T p.
    method : str
        The design method, as the generator names it.
    """

    poles_rad_s: tuple[complex, ...]
    discrete_poles: tuple[complex, ...]
    method: str


@dataclass(frozen=True)
class SlidingSurfaceRecord:
    """The sliding surface s = C e of the generated controller.

    Attributes
    ----------
    C : tuple of n floats
        The surface row, given in the TOML or designed.
    design : SurfaceDesignRecord or None
        The design record of a designed C; None for a C the TOML gave.
    """

    C: tuple[float, ...]
    design: SurfaceDesignRecord | None


def _complex(pairs: Any) -> tuple[complex, ...]:
    return tuple(complex(float(re), float(im)) for re, im in pairs)


def _measurement(plant: Mapping[str, Any]) -> MeasurementRecord:
    m = plant["measurement"]
    H = tuple(tuple(float(v) for v in row) for row in m["H"])
    return MeasurementRecord(H, tuple(str(n) for n in m["names"]), tuple(str(u) for u in m["units"]))


def _surface(plant: Mapping[str, Any]) -> SlidingSurfaceRecord:
    design = plant["sliding_surface_design"]
    record = (
        None
        if design is None
        else SurfaceDesignRecord(
            _complex(design["poles_rad_s"]), _complex(design["discrete_poles"]), str(design["method"])
        )
    )
    return SlidingSurfaceRecord(tuple(float(c) for c in plant["sliding_surface"]), record)


@dataclass(frozen=True, eq=False)
class Manifest:
    """A generated tree's manifest.

    Attributes
    ----------
    directory : Path
        The generated tree.
    source_hash : str
        ``sha256:...`` of the generator's inputs (in every banner).
    mode_names : tuple of str
        r IMM modes, index 0 nominal.
    sample_time : float
        T [s].
    max_z_limit : float
        Largest measurement validity bound the C accepts.
    tuning_layout : dict of str -> slice
        Fields of the packed tuning vector (length ``tuning_size``).
    default_tuning : dict
        The default of every tuning field (from ``model/eha/scenarios/paper.toml``).
    measurement : MeasurementRecord
        The plant's measurement H (m x n) with the outputs' names and units.
    sliding_surface : SlidingSurfaceRecord
        C (n,) and, for a designed C, its poles and method.
    document : dict
        The whole manifest (closed-loop layouts, library files, input digests, variant).
    """

    directory: Path
    source_hash: str
    mode_names: tuple[str, ...]
    sample_time: float
    max_z_limit: float
    tuning_size: int
    tuning_layout: dict[str, slice]
    default_tuning: dict[str, Any]
    measurement: MeasurementRecord
    sliding_surface: SlidingSurfaceRecord
    document: dict

    @property
    def n_modes(self) -> int:
        """r."""
        return len(self.mode_names)

    def _controller(self, controller: str) -> dict:
        controllers = self.document["closed_loop"]["controllers"]
        if controller not in controllers:
            raise ValueError(f"controller must be one of {tuple(controllers)}, got {controller!r}")
        return controllers[controller]

    def state_layout(self, controller: str) -> dict[str, slice]:
        """Fields of the closed-loop state of ``controller`` (``"smc"`` or ``"smc_imm"``)."""
        return _slices(self._controller(controller)["state_layout"])

    def state_size(self, controller: str) -> int:
        """Length of the closed-loop state."""
        return int(self._controller(controller)["state_size"])

    def output_rows(self, controller: str) -> tuple[int, ...]:
        """Rows of each per-step output of the rollouts (``x``, ``u``[, ``mu``, ``skipped``])."""
        return tuple(int(rows) for _, rows in self._controller(controller)["outputs"])

    def rollout_name(self, controller: str, n_steps: int) -> str:
        """Entry point of the rollout of ``n_steps`` steps (one of :attr:`chunks`)."""
        return self._controller(controller)["rollouts"][str(n_steps)]

    @property
    def chunks(self) -> tuple[int, ...]:
        """Chunk lengths of the rollouts, longest first."""
        return tuple(int(n) for n in self.document["closed_loop"]["chunks"])

    @property
    def plant_coefficients(self) -> int:
        """Length of one row of the plant table."""
        return int(self.document["closed_loop"]["plant_coefficients"])

    @property
    def plant_header(self) -> str:
        """Header of the plant step in C (``smcimm_plant_step``), for the closed loops the runtime
        builds around another controller (the single-precision one)."""
        return str(self.document["closed_loop"]["plant_step"]["header"])

    @property
    def covariance_upper(self) -> tuple[tuple[int, int], ...]:
        """Order of the stored upper-triangle entries of a covariance in the SMC-IMM state."""
        return tuple((int(a), int(b)) for a, b in self.document["closed_loop"]["covariance_upper"])

    @property
    def library_sources(self) -> tuple[str, ...]:
        """Files of the tree the library is compiled from."""
        return tuple(self.document["library"]["sources"])

    @property
    def library_units(self) -> tuple[str, ...]:
        """The library's translation units."""
        return tuple(self.document["library"]["units"])

    @property
    def private_step_header(self) -> str:
        """Header that includes a private copy of the steps (for C programs built beside the library)."""
        return str(self.document["library"]["private_step_header"])


def _read(path: Path) -> dict:
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ManifestError(f"{path}: missing; {_REGENERATE}") from None
    except (OSError, ValueError) as exc:
        raise ManifestError(
            f"{path}: expected the JSON manifest of `python -m codegen` ({exc}); {_REGENERATE}"
        ) from None
    if not isinstance(document, dict) or document.get("format") != _FORMAT:
        raise ManifestError(
            f"{path}: key 'format': expected {_FORMAT}, got "
            f"{document.get('format') if isinstance(document, dict) else document!r}; {_REGENERATE}"
        )
    return document


@functools.lru_cache(maxsize=32)
def _load(path: Path, mtime_ns: int) -> Manifest:
    document = _read(path)
    try:
        tuning = document["tuning"]
        return Manifest(
            path.parent,
            str(document["source_hash"]),
            tuple(document["modes"]),
            float(document["sample_time"]),
            float(document["limits"]["max_z_limit"]),
            int(tuning["size"]),
            _slices(tuning["layout"]),
            dict(document["default_tuning"]),
            _measurement(document["plant"]),
            _surface(document["plant"]),
            document,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ManifestError(
            f"{path}: expected the manifest of `python -m codegen`, missing or bad key {exc}; {_REGENERATE}"
        ) from None


def load_manifest(directory: str | Path | None = None) -> Manifest:
    """The manifest of ``directory`` (default :func:`smcimm.io.resources.generated_dir`).

    Raises
    ------
    ManifestError
        Missing or malformed (one line naming the file).
    """
    path = Path(directory if directory is not None else resources.generated_dir()) / MANIFEST_FILE
    try:
        mtime = path.stat().st_mtime_ns
    except OSError:
        mtime = -1
    return _load(path.resolve(), mtime)


def _sha256(path: Path) -> str | None:
    try:
        return "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def _current_file(name: str) -> Path:
    package, rest = name.split("/", 1)
    return resources.package_dir(package) / rest


def stale_inputs(manifest: Manifest) -> list[str]:
    """Generator inputs that differ from what ``manifest`` records: changed, missing or new files, another
    parameter file, other casadi or sympy versions (empty: the tree is current)."""
    inputs = manifest.document["inputs"]
    recorded: dict[str, str] = dict(inputs["files"])
    names = set(recorded)
    for pattern in inputs["patterns"]:
        package, glob = pattern.split("/", 1)
        root = resources.package_dir(package)
        names |= {f"{package}/{p.relative_to(root).as_posix()}" for p in root.glob(glob) if p.is_file()}
    changed = [name for name in sorted(names) if _sha256(_current_file(name)) != recorded.get(name)]
    parameters = inputs["parameters"]
    if parameters.get("file") and _sha256(_current_file(parameters["file"])) != parameters["sha256"]:
        changed.append(parameters["file"])
    for package, version in inputs["versions"].items():
        if _version(package) != version:
            changed.append(f"{package} {version} (installed: {_version(package)})")
    return changed


@functools.lru_cache(maxsize=32)
def _stale(directory: Path, mtime_ns: int) -> tuple[str, ...]:
    return tuple(stale_inputs(load_manifest(directory)))


def check_current(manifest: Manifest) -> None:
    """Raise :class:`StaleGeneratedError` unless ``manifest``'s tree was generated from the current sources.

    Checked once per process and tree (the sources do not change under a running simulation).
    """
    path = manifest.directory / MANIFEST_FILE
    changed = _stale(manifest.directory, path.stat().st_mtime_ns if path.exists() else -1)
    if changed:
        listed = ", ".join(changed[:3]) + (f" and {len(changed) - 3} more" if len(changed) > 3 else "")
        raise StaleGeneratedError(
            f"{manifest.directory}: stale, generated from other sources ({listed} "
            f"changed since); {_REGENERATE}"
        )
