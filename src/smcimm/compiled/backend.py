"""The ``"compiled"`` simulation backend (``smcimm.simulate.Backend`` protocol) on the C rollouts.

Register with ``smcimm.simulate.register_backend("compiled", compiled_backend)``. The factory builds
(or reuses) the shared library of the current sources under a :class:`LibraryPolicy`
(``smcimm.simulate.get_backend("compiled", policy=LibraryPolicy(build=False))`` for ``--no-build``);
a missing compiler, a failing compile or a refused build raises ``BackendUnavailableError`` carrying
the message, and the reference backend is unaffected. The same policy applies at first use (each
model's library is resolved, and checked against the current sources, when first needed).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from codegen.ccompile import CompileError, CompileSettings
from codegen.controller import ControllerModel
from smcimm.compiled.library import LibraryError, LibraryPolicy, library_for_model
from smcimm.compiled.rollout import ImmInit, Tuning, rollout_compiled

__all__ = ["CompiledBackend", "compiled_backend", "controller_model"]


def controller_model(models) -> ControllerModel:
    """Baked constants of a ``ControllerModels`` (its F, G and the SMC bounds)."""
    from smcimm.matrices import load_matrices

    generated = load_matrices()
    F, G = np.array(models.F, dtype=float), np.array(models.G, dtype=float)
    names = generated.mode_names if len(generated.mode_names) == len(F) else tuple(
        f"mode{i}" for i in range(len(F)))
    return ControllerModel(names, F, G, np.array(models.smc.sliding_surface, dtype=float),
                           np.array(models.smc.F_tilde_max, dtype=float),
                           np.array(models.smc.G_tilde_max, dtype=float), generated.source_hash,
                           gain_offset=float(models.smc.gain_offset))


class CompiledBackend:
    """Rollouts in compiled C; same inputs and outputs as ``smcimm.simulate.ReferenceBackend``.

    Parameters
    ----------
    settings : CompileSettings, optional
        Compiler settings for the (one-time) library build; overrides ``policy.settings``.
    policy : LibraryPolicy, optional
        Build or refuse (``--no-build``), directories; see :mod:`smcimm.compiled.library`.
    """

    name = "compiled"

    def __init__(self, settings: CompileSettings | None = None, *,
                 policy: LibraryPolicy = LibraryPolicy()) -> None:
        self.policy = policy if settings is None else dataclasses.replace(policy, settings=settings)
        self._libraries: dict[int, tuple[object, ControllerModel, str]] = {}

    def _library(self, models) -> tuple[ControllerModel, str]:
        cached = self._libraries.get(id(models))
        if cached is not None and cached[0] is models:
            return cached[1], cached[2]
        model = controller_model(models)
        library = str(self.library(model))
        self._libraries[id(models)] = (models, model, library)
        return model, library

    def library(self, model: ControllerModel):
        """The library of ``model`` under this backend's policy.

        Raises
        ------
        smcimm.simulate.BackendUnavailableError
            No compiler, a failing compile, missing sources, or a build refused by the policy.
        """
        from smcimm.simulate import BackendUnavailableError

        try:
            return library_for_model(model, policy=self.policy)
        except (CompileError, LibraryError) as exc:
            raise BackendUnavailableError(f"compiled backend unavailable: {exc}") from exc

    def _run(self, controller: str, inputs, models) -> dict[str, np.ndarray]:
        model, library = self._library(models)
        imm = ImmInit(inputs.initial_estimate, models.initial_covariance, models.mode_probabilities0)
        return rollout_compiled(controller, inputs.desired, inputs.process_noise, inputs.measurement_noise,
                                inputs.mode_index, inputs.plant_coefficients, inputs.initial_state, imm,
                                Tuning.from_models(models), model=model, library=library)

    def rollout_smc(self, inputs, models) -> dict[str, np.ndarray]:
        """Standard SMC closed loop: keys ``x`` (N, 3), ``z`` (N, 3), ``u`` (N,)."""
        return self._run("smc", inputs, models)

    def rollout_smc_imm(self, inputs, models) -> dict[str, np.ndarray]:
        """SMC-IMM closed loop: keys ``x``, ``z``, ``u``, ``mu`` (N, r), ``skipped`` (N,) bool."""
        return self._run("smc_imm", inputs, models)


def compiled_backend(policy: LibraryPolicy = LibraryPolicy()) -> CompiledBackend:
    """Factory for ``smcimm.simulate.register_backend``: resolves (builds, unless ``policy.build`` is
    False) the library of the generated matrices (``policy.generated/eha_matrices.json``) up front.

    Parameters
    ----------
    policy : LibraryPolicy

    Raises
    ------
    smcimm.simulate.BackendUnavailableError
        If the library cannot be had (no compiler, compile error, missing generated sources, or, with
        ``policy.build`` False, not built for the current sources / generated/ stale).
    """
    from smcimm.matrices import MatricesError, load_matrices
    from smcimm.simulate import BackendUnavailableError

    backend = CompiledBackend(policy=policy)
    try:
        model = ControllerModel.from_document(load_matrices(policy.generated / "eha_matrices.json"))
    except MatricesError as exc:
        raise BackendUnavailableError(f"compiled backend unavailable: {exc}") from exc
    backend.library(model)
    return backend
