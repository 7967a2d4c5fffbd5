"""Build every generated file in memory: ``{relative name: bytes}``. Nothing is written here."""

from __future__ import annotations

import hashlib
from pathlib import Path

import casadi
import sympy

from codegen.ctemplate import template_files
from codegen.embedded import controller_outputs
from codegen.linearise import LinearModels, linearise
from codegen.render import matrices_document, render_header, render_json
from model.parameters import ParameterSet

__all__ = ["source_hash", "build_outputs"]

_MODEL_DIR = Path(__file__).resolve().parents[1] / "model"
_CODEGEN_DIR = Path(__file__).resolve().parent


def _input_files() -> list[tuple[str, bytes]]:
    """Model and generator sources and the C templates, named relative to the checkout so the hash is
    location-free."""
    files = sorted(_MODEL_DIR.glob("*.py")) + sorted(_CODEGEN_DIR.glob("*.py")) + template_files()
    return [(f.relative_to(_CODEGEN_DIR.parent).as_posix(), f.read_bytes()) for f in files]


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
    items = _input_files() + [
        ("parameters", parameters.source),
        ("casadi", casadi.__version__.encode()),
        ("sympy", sympy.__version__.encode()),
    ]
    for name, content in items:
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
    return files, models, document

