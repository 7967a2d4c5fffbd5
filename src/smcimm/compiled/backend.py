"""The ``"compiled"`` simulation backend (``smcimm.simulate.Backend`` protocol) on the C rollouts.

Register with ``smcimm.simulate.register_backend("compiled", compiled_backend)``. The factory builds
(or reuses) the shared library; a missing compiler or a failing compile raises
``BackendUnavailableError`` carrying the compiler's message, and the reference backend is unaffected.
"""

from __future__ import annotations

import numpy as np

from codegen.ccompile import CompileError, CompileSettings
from codegen.controller import ControllerModel
from smcimm.compiled.library import LibraryError, library_for_model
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
                           np.array(models.smc.G_tilde_max, dtype=float), generated.source_hash)


class CompiledBackend:
    """Rollouts in compiled C; same inputs and outputs as ``smcimm.simulate.ReferenceBackend``.

    Parameters
    ----------
    settings : CompileSettings, optional
        Compiler settings for the (one-time) library build.
    """

    name = "compiled"

    def __init__(self, settings: CompileSettings = CompileSettings()) -> None:
        self._settings = settings
        self._libraries: dict[int, tuple[object, ControllerModel, str]] = {}

    def _library(self, models) -> tuple[ControllerModel, str]:
        cached = self._libraries.get(id(models))
        if cached is not None and cached[0] is models:
            return cached[1], cached[2]
        model = controller_model(models)
        library = str(library_for_model(model, settings=self._settings))
        self._libraries[id(models)] = (models, model, library)
        return model, library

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


def compiled_backend() -> CompiledBackend:
    """Factory for ``smcimm.simulate.register_backend``: builds the default library up front.

    Raises
    ------
    smcimm.simulate.BackendUnavailableError
        If the library cannot be built (no compiler, compile error, missing generated sources).
    """
    from smcimm.compiled.rollout import default_model
    from smcimm.simulate import BackendUnavailableError

    backend = CompiledBackend()
    try:
        library_for_model(default_model())
    except (CompileError, LibraryError) as exc:
        raise BackendUnavailableError(f"compiled backend unavailable: {exc}") from exc
    return backend
