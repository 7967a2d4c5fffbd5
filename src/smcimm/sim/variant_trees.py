"""Explicit tooling steps that call the generator: the runtime's only door to ``codegen``.

The default runtime path (loading generated/, simulating, reporting) never imports ``codegen`` or
sympy. A scenario whose modelling error sits in the controller (``modelling_error.where =
"controller"``) needs controller matrices re-linearised with the error's parameter factors, i.e. a
generated tree of its own: :func:`generate_variant` generates it (sympy, once) into the build
directory and returns its path, which ``smcimm.sim.simulate.controller_setup`` and the compiled backend
then use like generated/. The certified gain (``controller.gain = "certified"``) bakes other bounds
into the C and is such a variant too (no sympy: only the constants differ). ``python -m smcimm reproduce`` and
``sweep`` call it when a scenario asks for it. The same module gives the report its re-linearisations and the
benchmark the CasADi VM rollout.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from smcimm.io import resources
from smcimm.io.generated_manifest import ManifestError, check_current, load_manifest, stale_inputs
from smcimm.sim.plant import noise_scale
from smcimm.sim.simulate import gain_bounds

__all__ = ["needs_variant", "variant_dir", "generate_variant", "relinearised_modes", "vm_rollout_function"]


def needs_variant(scenario) -> bool:
    """True when the compiled controller of ``scenario`` differs from generated/'s: its modelling error
    sits in the controller, or its gain is the certified one (other bounds baked into the C)."""
    return scenario.modelling_error.where == "controller" or scenario.controller.gain == "certified"


def _variant_key(scenario) -> dict:
    """What a variant tree depends on besides the base tree: the controller-side factors and, for the
    certified gain, the scenario settings its bounds are computed from."""
    key: dict = {}
    if scenario.modelling_error.where == "controller":
        key["factors"] = dict(sorted(scenario.modelling_error.factors.items()))
    if scenario.controller.gain == "certified":
        key["gain"] = {
            "name": "certified",
            "v_max": [float(v) for v in scenario.controller.v_max],
            "Q": np.asarray(scenario.imm.process_noise_covariance, float).tolist(),
            "noise_scale": float(noise_scale(scenario)),
        }
    return key


def _variant_hash(base_hash: str, key: Mapping, parameters: bytes) -> str:
    text = json.dumps(
        {"of": base_hash, **key, "parameters": hashlib.sha256(parameters).hexdigest()}, sort_keys=True
    )
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


def variant_dir(scenario, generated_dir: str | Path | None = None) -> Path:
    """Where the variant tree of ``scenario`` lives: ``<build dir>/variants/<hash>`` (the hash of the
    base tree's source hash, the controller-side factors, the certified gain's inputs and the
    parameter file)."""
    base = load_manifest(generated_dir)
    digest = _variant_hash(base.source_hash, _variant_key(scenario), scenario.parameters.source)
    return resources.build_dir() / "variants" / digest[len("sha256:") : len("sha256:") + 16]


def _bounds_match(scenario, directory: Path) -> bool:
    """The tree's baked bounds are those :func:`smcimm.sim.simulate.gain_bounds` gives its F, G now."""
    document = json.loads((directory / "eha_matrices.json").read_text(encoding="utf-8"))
    F = np.array([m["F"] for m in document["modes"]], dtype=float)
    G = np.array([m["G"] for m in document["modes"]], dtype=float).reshape(len(F), 3)
    F_tilde, G_tilde, offset = gain_bounds(scenario, F, G)
    return (
        np.array_equal(np.asarray(document["F_tilde_max"], float).reshape(3, 3), F_tilde)
        and np.array_equal(np.asarray(document["G_tilde_max"], float).reshape(3), np.ravel(G_tilde))
        and float(document.get("gain_offset", 0.0)) == float(offset)
    )


def relinearised_modes(parameters, mode_names, factors: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """F (r, 3, 3) and G (r, 3) of ``mode_names`` linearised with the parameters multiplied by ``factors``
    (the generator's :func:`codegen.design.linearise.linearise_mode`; sympy)."""
    # the generator (sympy): only on this explicit step, never on the runtime's default path
    from codegen.design.linearise import linearise_mode

    pairs = [linearise_mode(parameters, name, dict(factors)) for name in mode_names]
    return np.stack([F for F, _ in pairs]), np.stack([G for _, G in pairs])


def generate_variant(scenario, generated_dir: str | Path | None = None) -> Path:
    """Generate (once; reused while current) the tree of ``scenario``'s controller variant.

    The tree is generated/'s with, for a controller-side modelling error, every mode's F and G
    re-linearised with ``scenario.modelling_error.factors`` (the sliding surface stays the generated
    one), and with the bounds F̃max, G̃max and the constant ``gain_offset`` of the scenario's
    ``controller.gain`` (:func:`smcimm.sim.simulate.gain_bounds`: the generated bounds for "paper", the
    certified ones of docs/stability.md otherwise): its ``eha_matrices.json``, controller C and
    manifest, written atomically.

    Parameters
    ----------
    scenario : smcimm.sim.scenario.Scenario
    generated_dir : str or Path, optional
        The base tree (default generated/); must be current.

    Returns
    -------
    Path
        The variant's generated tree.

    Raises
    ------
    smcimm.io.generated_manifest.StaleGeneratedError
        The base tree is stale (run ``python -m codegen``).
    """
    base = load_manifest(generated_dir)
    check_current(base)
    target = variant_dir(scenario, base.directory)
    try:
        if not stale_inputs(load_manifest(target)) and _bounds_match(scenario, target):
            return target
    except ManifestError:
        pass
    # the generator: only on this explicit step, never on the runtime's default path
    from codegen.emit.firmware_api import controller_outputs
    from codegen.emit.manifest import manifest_outputs
    from codegen.emit.matrices_text import render_json
    from codegen.emit.tree import write_tree
    from codegen.generate import INPUT_PATTERNS, source_items

    key = _variant_key(scenario)
    digest = _variant_hash(base.source_hash, key, scenario.parameters.source)
    document, variant = _variant_document(scenario, base, key, digest)
    files = {"eha_matrices.json": render_json(document), **controller_outputs(document, digest)}
    files.update(
        manifest_outputs(document, files, source_items(scenario.parameters), INPUT_PATTERNS, variant)
    )
    write_tree(files, target)
    return target


def _variant_document(scenario, base, key: dict, digest: str) -> tuple[dict, dict]:
    """The variant's ``eha_matrices.json`` document (the base tree's, with the controller's
    re-linearised modes and/or certified bounds of ``key``, stamped with ``digest``) and its
    ``variant`` record."""
    document = json.loads((base.directory / "eha_matrices.json").read_text(encoding="utf-8"))
    variant = {"of": base.source_hash}
    if "factors" in key:
        F, G = relinearised_modes(scenario.parameters, base.mode_names, key["factors"])
        for mode, F_i, G_i in zip(document["modes"], F, G):
            mode["F"], mode["G"] = F_i.tolist(), [[float(v)] for v in G_i]
        variant.update(where="controller", factors=key["factors"])
    if "gain" in key:
        F = np.array([m["F"] for m in document["modes"]], dtype=float)
        G = np.array([m["G"] for m in document["modes"]], dtype=float).reshape(len(F), 3)
        F_tilde, G_tilde, offset = gain_bounds(scenario, F, G)
        document["F_tilde_max"] = np.asarray(F_tilde, float).tolist()
        document["G_tilde_max"] = [[float(v)] for v in np.ravel(G_tilde)]
        document["gain_offset"] = float(offset)
        variant["gain"] = "certified"
    document["_do_not_edit"] = document["_do_not_edit"].replace(base.source_hash, digest)
    document["source_hash"] = digest
    return document, variant


def vm_rollout_function(generated_dir: str | Path | None, controller: str, n_steps: int):
    """The CasADi VM rollout of a generated tree's controller (the generator's
    :func:`codegen.design.closed_loop_graph.vm_rollout_function` on the tree's matrices), for the
    benchmark."""
    # the generator's CasADi graphs: only for the benchmark's VM rollout
    from codegen.design.closed_loop_graph import vm_rollout_function as build
    from codegen.design.controller_graph import ControllerConstants

    directory = load_manifest(generated_dir).directory
    document = json.loads((directory / "eha_matrices.json").read_text(encoding="utf-8"))
    return build(ControllerConstants.from_document(document), controller, n_steps)
