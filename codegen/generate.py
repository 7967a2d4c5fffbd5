"""Build every generated file in memory: ``{relative name: bytes}``. Nothing is written here."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import casadi
import numpy as np
import sympy

import model
from codegen.design import tuning as tuning_defaults
from codegen.design.linearise import LinearModels, linearise
from codegen.emit.example import board_outputs
from codegen.emit.firmware_api import controller_outputs
from codegen.emit.manifest import manifest_outputs
from codegen.emit.matrices_text import matrices_document, render_header, render_json
from model.parameters import ParameterSet

__all__ = ["INPUT_PATTERNS", "input_files", "source_items", "source_hash", "build_outputs"]

_PACKAGES = {"model": Path(model.__file__).resolve().parent, "codegen": Path(__file__).resolve().parent}
#: Source files of the generator's inputs, relative to the checkout (or the installed packages).
INPUT_PATTERNS = ("model/**/*.py", "codegen/**/*.py", "codegen/emit/templates/*")


def input_files() -> list[tuple[str, bytes]]:
    """Model and generator sources and the C templates (:data:`INPUT_PATTERNS`), named relative to the
    checkout so the hash is location-free; the default tuning's scenario file last
    (``model/eha/scenarios/paper.toml``, see :mod:`codegen.design.tuning`)."""
    files = []
    for pattern in INPUT_PATTERNS:
        package, glob = pattern.split("/", 1)
        root = _PACKAGES[package]
        files += [
            (f"{package}/{f.relative_to(root).as_posix()}", f.read_bytes())
            for f in sorted(root.glob(glob))
            if f.is_file()
        ]
    tuning = tuning_defaults.DEFAULT_TUNING_FILE  # looked up when called, as default_tuning reads it
    return files + [(f"model/eha/scenarios/{tuning.name}", tuning.read_bytes())]


def source_items(parameters: ParameterSet) -> list[tuple[str, bytes]]:
    """Everything :func:`source_hash` digests, in order: :func:`input_files`, the parameter file's
    content (``"parameters"``) and the casadi and sympy versions."""
    return input_files() + [
        ("parameters", parameters.source),
        ("casadi", casadi.__version__.encode()),
        ("sympy", sympy.__version__.encode()),
    ]


def source_hash(parameters: ParameterSet) -> str:
    """sha256 of the generator's inputs: model sources, parameter file content, generator sources,
    and the casadi and sympy versions (generated output depends on them).

    Parameters
    ----------
    parameters : ParameterSet

    Returns
    -------
    str
        ``"sha256:<64 hex digits>"``.
    """
    digest = hashlib.sha256()
    for name, content in source_items(parameters):
        digest.update(name.encode() + b"\0" + str(len(content)).encode() + b"\0" + content)
    return "sha256:" + digest.hexdigest()


def _with_measurement(document: dict, parameters: ParameterSet) -> dict:
    """``document`` with the measurement z = H x + v after the input: ``measurement`` (output names),
    ``measurement_units`` and ``H`` (m x n)."""
    measurement = parameters.measurement
    if measurement is None:
        return document
    out = {}
    for key, value in document.items():
        out[key] = value
        if key == "input_unit":
            out["measurement"] = list(measurement.names)
            out["measurement_units"] = list(measurement.units)
            out["H"] = [list(row) for row in measurement.H]
    return out


def _with_mode_values(document: dict, parameters: ParameterSet) -> dict:
    """``document`` with ``values`` (SI) after ``multipliers`` in each mode that sets parameter values;
    a model whose modes only multiply (the EHA's) is unchanged."""
    if not parameters.mode_values:
        return document
    modes = []
    for mode in document["modes"]:
        values = parameters.mode_values.get(mode["name"])
        entry = {}
        for key, value in mode.items():
            entry[key] = value
            if key == "multipliers" and values:
                entry["values"] = dict(values)
        modes.append(entry)
    return {**document, "modes": modes}


def _with_surface_design(document: dict, models: LinearModels, sample_time: float) -> dict:
    """``document`` with ``sliding_surface_design`` after ``sliding_surface`` when C was designed: the
    requested continuous-time poles [rad/s] (complex ones as ``[re, im]``), their forward-Euler images
    ``1 + T p``, the eigenvalues of the discrete sliding dynamics on the nominal mode (computed, not
    eigenvalues, so the file does not depend on the LAPACK build; ``tests/codegen/design/test_surface.py``
    checks the eigenvalues) and the method. A given C adds nothing (the EHA's document is unchanged)."""
    design = models.surface_design
    if design is None:
        return document

    def pair(p: complex) -> list[float]:
        return [float(np.real(p)), float(np.imag(p))]

    record = {
        "poles_rad_s": [pair(p) for p in design.poles_rad_s],
        "discrete_poles": [pair(1.0 + sample_time * p) for p in design.poles_rad_s],
        "method": f"regular form (Edwards and Spurgeon), control.{design.method} on mode "
        f"'{models.mode_names[0]}', C G = |G| on that mode",
    }
    out = {}
    for key, value in document.items():
        out[key] = value
        if key == "sliding_surface":
            out["sliding_surface_design"] = record
    return out


def build_outputs(parameters: ParameterSet) -> tuple[dict[str, bytes], LinearModels, dict]:
    """Every file of ``generated/`` for one parameter set.

    Parameters
    ----------
    parameters : ParameterSet

    Returns
    -------
    files : dict of str -> bytes
        Relative name -> exact content.
    models : LinearModels
        The linearised models (for printing).
    document : dict
        The matrices contract (content of ``eha_matrices.json``).
    """
    digest = source_hash(parameters)
    models = linearise(parameters)
    if models.surface_design is not None:  # the designed C is written where a given C would be
        parameters = dataclasses.replace(parameters, sliding_surface=tuple(models.sliding_surface.tolist()))
    document = _with_surface_design(
        _with_measurement(
            _with_mode_values(matrices_document(parameters, models, digest), parameters), parameters
        ),
        models,
        parameters.sample_time,
    )
    files = {
        "eha_matrices.json": render_json(document),
        "eha_matrices.h": render_header(document),
    }
    files.update(controller_outputs(document, digest))
    files.update(board_outputs(digest, float(document["sample_time"])))
    files.update(manifest_outputs(document, files, source_items(parameters), INPUT_PATTERNS))
    return files, models, document
