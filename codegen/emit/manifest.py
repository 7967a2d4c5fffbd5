"""The manifest of a generated tree (``smcimm_manifest.json``): what the runtime needs to use the C.

The runtime (``smcimm``) never imports the generator. Everything it needs to drive the compiled
library is in this file: the mode names, the state, tuning and per-step layouts of the closed-loop
rollouts, their entry-point names and chunk lengths, the limits the C enforces, the plant the C was
generated for (``plant``: state, input and measurement names and units, the measurement matrix H and
the sliding surface C with its design record when C was designed from poles), the default tuning
(the double API's and the runtime's; ``embedded`` gives each firmware API's z_limit bounds), the
library's source files, and the digest of every generator input, so that a stale tree is detected
without the generator (the runtime compares the recorded digests with the files).

Also ``smcimm_step_private.h``: the private include of ``smcimm_step.c``
(:func:`codegen.emit.casadi_c.private_step_include`) as a file, for C programs built beside the library (the
benchmark's plain C loop).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

from codegen.design import closed_loop_graph as cl
from codegen.design import controller_graph as ctl
from codegen.design.tuning import default_tuning
from codegen.emit import casadi_c as cgen
from codegen.emit.firmware_api import MAX_Z_LIMIT, firmware_files, precision_default_tuning
from codegen.emit.firmware_kernels import PLANT_FUNCTION, PLANT_HEADER
from codegen.emit.matrices_text import render_json
from codegen.emit.precision import PRECISIONS
from codegen.emit.tree import banner, banner_line
from model import COEFFICIENT_NAMES
from model.parameters import DEFAULT_PARAMETER_FILE

__all__ = [
    "MANIFEST_FILE",
    "PRIVATE_STEP_HEADER",
    "PRIVATE_PREFIX",
    "LIBRARY_SOURCES",
    "LIBRARY_UNITS",
    "manifest_document",
    "manifest_outputs",
]

MANIFEST_FILE = "smcimm_manifest.json"
PRIVATE_STEP_HEADER = "smcimm_step_private.h"
#: Prefix of the internal symbols of the private copy in :data:`PRIVATE_STEP_HEADER`.
PRIVATE_PREFIX = "smcimm_private_"
#: Files of a generated tree that the simulation library is compiled from (headers included).
LIBRARY_SOURCES = (f"{cgen.STEP_FILE}.c", f"{cgen.STEP_FILE}.h", f"{cgen.ROLLOUT_FILE}.c")
#: The library's translation units.
LIBRARY_UNITS = (f"{cgen.STEP_FILE}.c", f"{cgen.ROLLOUT_FILE}.c")
#: Version of the manifest's layout; the runtime refuses other versions.
FORMAT = 1


def _sha256(content: bytes) -> str:
    return "sha256:" + hashlib.sha256(content).hexdigest()


def _slices(layout: dict[str, slice]) -> dict[str, list[int]]:
    return {name: [s.start, s.stop] for name, s in layout.items()}


def _inputs(items: Sequence[tuple[str, bytes]], patterns: Sequence[str]) -> dict:
    """Digests of the generator's inputs (``codegen.generate.source_items``), for the staleness check."""
    files = {name: _sha256(content) for name, content in items if "/" in name}
    named = dict(items)
    parameters = named["parameters"]
    default = DEFAULT_PARAMETER_FILE.is_file() and DEFAULT_PARAMETER_FILE.read_bytes() == parameters
    return {
        "patterns": list(patterns),
        "files": files,
        "parameters": {"file": "model/eha/eha.toml" if default else None, "sha256": _sha256(parameters)},
        "versions": {"casadi": named["casadi"].decode(), "sympy": named["sympy"].decode()},
    }


def _plant(document: dict) -> dict:
    """The plant the tree was generated for, copied from the matrices contract: states, input, the
    measurement z = H x + v (H m x n, each output named and with its unit) and the sliding surface C
    (1 x n, s = C e) with ``sliding_surface_design`` (the requested poles [rad/s] as ``[re, im]``,
    their forward-Euler images ``1 + T p`` and the method; None for a C given in the file)."""
    return {
        "state": list(document["state"]),
        "state_units": list(document["state_units"]),
        "input": document["input"],
        "input_unit": document["input_unit"],
        "measurement": {
            "names": list(document["measurement"]),
            "units": list(document["measurement_units"]),
            "H": [list(row) for row in document["H"]],
        },
        "sliding_surface": list(document["sliding_surface"]),
        "sliding_surface_design": document.get("sliding_surface_design"),
    }


def _closed_loop(n_modes: int) -> dict:
    controllers = {}
    for controller in cl.CONTROLLERS:
        layout = cl.smc_state_slices() if controller == "smc" else cl.imm_state_slices(n_modes)
        controllers[controller] = {
            "state_size": cl.state_size(controller, n_modes),
            "state_layout": _slices(layout),
            "outputs": [
                [name, rows]
                for name, rows in zip(cl.output_names(controller), cl.output_rows(controller, n_modes))
            ],
            "rollouts": {str(n): cgen.rollout_name(controller, n) for n in cgen.ROLLOUT_CHUNKS},
        }
    return {
        "plant_coefficients": cl.N_COEFFICIENTS,
        "plant_coefficient_names": list(COEFFICIENT_NAMES),
        "plant_step": {"header": PLANT_HEADER, "function": PLANT_FUNCTION},
        "covariance_upper": [list(p) for p in cl.UPPER],
        "rollout_inputs": ["state", "tuning", "table", "xd", "W", "V", "mode"],
        "chunks": list(cgen.ROLLOUT_CHUNKS),
        "controllers": controllers,
    }


def _embedded(mode_names: Sequence[str]) -> dict:
    """The firmware APIs of the tree: files, C type, and the z_limit bounds of each precision (the
    single-precision API caps the scenario's default z_limit at its largest accepted value)."""
    return {
        p.name: {
            "api": p.api,
            "real": p.real,
            "files": list(firmware_files(p)),
            "max_z_limit": p.max_z_limit,
            "default_z_limit": precision_default_tuning(mode_names, p)["z_limit"],
        }
        for p in PRECISIONS
    }


def manifest_document(
    document: dict,
    files: dict[str, bytes],
    items: Sequence[tuple[str, bytes]],
    patterns: Sequence[str],
    variant: dict | None = None,
) -> dict:
    """The manifest of a generated tree as a plain dictionary.

    Parameters
    ----------
    document : dict
        The matrices contract (``eha_matrices.json``).
    files : dict of str -> bytes
        The tree's other files (their digests are recorded).
    items : sequence of (str, bytes)
        ``codegen.generate.source_items`` of the run.
    patterns : sequence of str
        ``codegen.generate.INPUT_PATTERNS``: the runtime also looks for new files matching them.
    variant : dict, optional
        For a tree generated for a scenario variant: what it differs in (recorded as given).
    """
    mode_names = [m["name"] for m in document["modes"]]
    n_modes = len(mode_names)
    source_hash = document["source_hash"]
    return {
        "_do_not_edit": banner_line(source_hash),
        "format": FORMAT,
        "source_hash": source_hash,
        "inputs": _inputs(items, patterns),
        "variant": variant,
        "sample_time": document["sample_time"],
        "modes": mode_names,
        "plant": _plant(document),
        "limits": {"max_z_limit": MAX_Z_LIMIT},
        "tuning": {"size": ctl.tuning_size(n_modes), "layout": _slices(ctl.tuning_layout(n_modes))},
        "default_tuning": default_tuning(mode_names),
        "embedded": _embedded(mode_names),
        "closed_loop": _closed_loop(n_modes),
        "library": {
            "sources": list(LIBRARY_SOURCES),
            "units": list(LIBRARY_UNITS),
            "private_step_header": PRIVATE_STEP_HEADER,
            "private_prefix": PRIVATE_PREFIX,
        },
        "files": {name: _sha256(content) for name, content in sorted(files.items())},
    }


def private_step_header(source_hash: str) -> bytes:
    """``smcimm_step_private.h``: banner and :func:`codegen.emit.casadi_c.private_step_include` text."""
    return (banner(source_hash) + cgen.private_step_include(PRIVATE_PREFIX)).encode("utf-8")


def manifest_outputs(
    document: dict,
    files: dict[str, bytes],
    items: Sequence[tuple[str, bytes]],
    patterns: Sequence[str],
    variant: dict | None = None,
) -> dict[str, bytes]:
    """:data:`PRIVATE_STEP_HEADER` and :data:`MANIFEST_FILE` of a tree whose other files are ``files``."""
    out = {PRIVATE_STEP_HEADER: private_step_header(document["source_hash"])}
    manifest = manifest_document(document, {**files, **out}, items, patterns, variant)
    return {**out, MANIFEST_FILE: render_json(manifest)}
