"""The ``"compiled"`` simulation backend (``smcimm.simulate.Backend`` protocol) on the C rollouts.

Registered in ``smcimm.simulate`` as ``"compiled"``. The factory resolves (builds, unless the policy
says ``--no-build``) the library of the generated tree up front; a missing compiler, a failing compile
or a refused build raises :class:`smcimm.errors.BackendUnavailableError` carrying the message, and the
reference backend is unaffected. A controller setup whose constants come from another generated tree
(a scenario variant, :func:`smcimm.variants.generate_variant`) runs that tree's library, resolved under
the same policy when first needed.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from smcimm import resources
from smcimm.compiled.library import LibraryError, LibraryPolicy, library_for
from smcimm.compiled.rollout import ImmInit, Tuning, rollout_compiled
from smcimm.compiled.toolchain import CompileError, CompileSettings
from smcimm.errors import BackendUnavailableError
from smcimm.matrices import load_matrices

__all__ = ["CompiledBackend", "compiled_backend"]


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
    #: Floating-point type of the controller's arithmetic (``smcimm.compiled.single``: "single").
    precision = "double"
    #: How a generated tree becomes a library, and how a rollout runs on it (overridden per precision).
    build_library = staticmethod(library_for)
    rollout_function = staticmethod(rollout_compiled)

    def __init__(self, settings: CompileSettings | None = None, *,
                 policy: LibraryPolicy = LibraryPolicy()) -> None:
        self.policy = policy if settings is None else dataclasses.replace(policy, settings=settings)
        self._libraries: dict[Path, str] = {}
        self._checked: dict[tuple[Path, int], object] = {}   # setups checked (kept alive: ids stay unique)

    def library(self, generated_dir: str | Path | None = None) -> str:
        """The library of a generated tree (default generated/) under this backend's policy.

        Raises
        ------
        smcimm.errors.BackendUnavailableError
            No compiler, a failing compile, missing sources, or a build refused by the policy.
        smcimm.manifest.StaleGeneratedError
            The tree is not generated from the current sources.
        """
        directory = Path(generated_dir if generated_dir is not None else resources.generated_dir())
        cached = self._libraries.get(directory)
        if cached is None:
            try:
                cached = str(self.build_library(directory, self.policy))
            except (CompileError, LibraryError) as exc:
                unavailable = "compiled backend" if self.precision == "double" else f"{self.precision}-precision backend"
                raise BackendUnavailableError(f"{unavailable} unavailable: {exc}") from exc
            self._libraries[directory] = cached
        return cached

    def _check_models(self, setup) -> None:
        """The setup's F, G and gain bounds are the tree's baked ones (else the C would silently run
        other models or another gain)."""
        directory = setup.generated_dir if setup.generated_dir is not None else resources.generated_dir()
        key = (Path(directory), id(setup))
        if key in self._checked:
            return
        tree = load_matrices(Path(directory) / "eha_matrices.json")
        if not (np.array_equal(tree.F, setup.F) and np.array_equal(tree.G, setup.G)):
            raise ValueError(f"{directory}: its compiled controller has other mode models than the setup's F, G; "
                             "pass the tree generated for them (controller_setup(scenario, generated_dir))")
        offset = json.loads((Path(directory) / "eha_matrices.json").read_text(encoding="utf-8")).get("gain_offset", 0.0)
        smc = setup.smc
        if not (np.array_equal(tree.F_tilde_max, smc.F_tilde_max) and np.array_equal(tree.G_tilde_max, smc.G_tilde_max)
                and float(offset) == float(smc.gain_offset)):
            raise ValueError(f"{directory}: its compiled controller has other gain bounds (F_tilde_max, G_tilde_max, "
                             "gain_offset) than the setup's; for controller.gain = 'certified' pass the tree of "
                             "smcimm.variants.generate_variant(scenario)")
        self._checked[key] = setup

    def _run(self, controller: str, inputs, setup) -> dict[str, np.ndarray]:
        self._check_models(setup)
        library = self.library(setup.generated_dir)
        imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
        return self.rollout_function(controller, inputs.desired, inputs.process_noise, inputs.measurement_noise,
                                     inputs.mode_index, inputs.plant_coefficients, inputs.initial_state, imm,
                                     Tuning.from_setup(setup), generated_dir=setup.generated_dir, library=library)

    def rollout_smc(self, inputs, setup) -> dict[str, np.ndarray]:
        """Standard SMC closed loop: keys ``x`` (N, 3), ``z`` (N, 3), ``u`` (N,)."""
        return self._run("smc", inputs, setup)

    def rollout_smc_imm(self, inputs, setup) -> dict[str, np.ndarray]:
        """SMC-IMM closed loop: keys ``x``, ``z``, ``u``, ``mu`` (N, r), ``skipped`` (N,) bool."""
        return self._run("smc_imm", inputs, setup)


def compiled_backend(policy: LibraryPolicy = LibraryPolicy()) -> CompiledBackend:
    """Factory for ``smcimm.simulate.register_backend``: resolves (builds, unless ``policy.build`` is
    False) the library of the generated tree up front.

    Raises
    ------
    smcimm.errors.BackendUnavailableError
        If the library cannot be had (no compiler, compile error, missing generated sources, or, with
        ``policy.build`` False, not built).
    smcimm.manifest.StaleGeneratedError
        generated/ is not generated from the current sources.
    """
    backend = CompiledBackend(policy=policy)
    backend.library()
    return backend
