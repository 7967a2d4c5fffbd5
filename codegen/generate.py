"""Build every generated file in memory: ``{relative name: bytes}``. Nothing is written here."""

from __future__ import annotations

import hashlib
from pathlib import Path

import casadi
import sympy

import model
from codegen.design.linearise import LinearModels, linearise
from codegen.design.tuning import DEFAULT_TUNING_FILE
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
    tuning = DEFAULT_TUNING_FILE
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
    document = matrices_document(parameters, models, digest)
    files = {
        "eha_matrices.json": render_json(document),
        "eha_matrices.h": render_header(document),
    }
    files.update(controller_outputs(document, digest))
    files.update(board_outputs(digest, float(document["sample_time"])))
    files.update(manifest_outputs(document, files, source_items(parameters), INPUT_PATTERNS))
    return files, models, document
