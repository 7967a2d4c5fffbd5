"""The ``"compiled"`` simulation backend (``smcimm.sim.simulate.Backend`` protocol) on the C rollouts.

Registered in ``smcimm.sim.simulate`` as ``"compiled"``. The factory resolves (builds, unless the policy
says ``--no-build``) the library of the generated tree up front; a missing compiler, a failing compile
or a refused build raises :class:`smcimm.errors.BackendUnavailableError` carrying the message, and the
reference backend is unaffected. A controller setup whose constants come from another generated tree
(a scenario variant, :func:`smcimm.sim.variant_trees.generate_variant`) runs that tree's library, resolved
under the same policy when first needed. :meth:`CompiledBackend.measured_rollouts` runs a seed's two closed
loops through the measured rollout (:mod:`smcimm.sim.compiled.measured`), which accumulates the run's
metrics as it goes; :func:`smcimm.sim.simulate.simulate` uses it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from smcimm.errors import BackendUnavailableError
from smcimm.io import resources
from smcimm.io.generated_manifest import load_manifest
from smcimm.io.matrices import load_matrices
from smcimm.sim.compiled.faulted import rollout_stuck
from smcimm.sim.compiled.library import LibraryError, LibraryPolicy, library_for
from smcimm.sim.compiled.measured import measured_function, measured_rollout
from smcimm.sim.compiled.rollout import (
    ClosedLoopStream,
    ImmInit,
    Tuning,
    closed_loop_state,
    rollout_compiled,
    tuning_vector,
)
from smcimm.sim.compiled.toolchain import CompileError, CompileSettings

__all__ = ["CompiledBackend", "compiled_backend"]


class CompiledBackend:
    """Rollouts in compiled C; same inputs and outputs as ``smcimm.sim.simulate.ReferenceBackend``.

    Parameters
    ----------
    settings : CompileSettings, optional
        Compiler settings for the (one-time) library build; overrides ``policy.settings``.
    policy : LibraryPolicy, optional
        Build or refuse (``--no-build``), directories; see :mod:`smcimm.sim.compiled.library`.
    """

    name = "compiled"
    #: Floating-point type of the controller's arithmetic (``smcimm.sim.compiled.single``: "single").
    precision = "double"
    #: How a generated tree becomes a library, and how a rollout runs on it (overridden per precision).
    build_library = staticmethod(library_for)
    rollout_function = staticmethod(rollout_compiled)
    #: The closed loop run block after block, for inputs with stuck sensors (:mod:`.faulted`).
    stream_class = ClosedLoopStream

    def __init__(
        self, settings: CompileSettings | None = None, *, policy: LibraryPolicy = LibraryPolicy()
    ) -> None:
        self.policy = policy if settings is None else dataclasses.replace(policy, settings=settings)
        self._libraries: dict[Path, str] = {}
        # keyed by the setup itself (a frozen record compared by identity, eq=False), kept alive by the key
        self._checked: set[tuple[Path, object]] = set()  # (tree, setup) pairs whose models were checked
        self._prepared: dict[object, tuple] = {}  # measured rollouts' constants per setup

    def library(self, generated_dir: str | Path | None = None) -> str:
        """The library of a generated tree (default generated/) under this backend's policy.

        Raises
        ------
        smcimm.errors.BackendUnavailableError
            No compiler, a failing compile, missing sources, or a build refused by the policy.
        smcimm.io.generated_manifest.StaleGeneratedError
            The tree is not generated from the current sources.
        """
        directory = Path(generated_dir if generated_dir is not None else resources.generated_dir())
        cached = self._libraries.get(directory)
        if cached is None:
            try:
                cached = str(self.build_library(directory, self.policy))
            except (CompileError, LibraryError) as exc:
                unavailable = (
                    "compiled backend"
                    if self.precision == "double"
                    else f"{self.precision}-precision backend"
                )
                raise BackendUnavailableError(f"{unavailable} unavailable: {exc}") from exc
            self._libraries[directory] = cached
        return cached

    def _check_models(self, setup) -> None:
        """The setup's F, G and gain bounds are the tree's baked ones (else the C would silently run
        other models or another gain)."""
        directory = setup.generated_dir if setup.generated_dir is not None else resources.generated_dir()
        key = (Path(directory), setup)
        if key in self._checked:
            return
        tree = load_matrices(Path(directory) / "eha_matrices.json")
        if not (np.array_equal(tree.F, setup.F) and np.array_equal(tree.G, setup.G)):
            raise ValueError(
                f"{directory}: its compiled controller has other mode models than the setup's F, G; "
                "pass the tree generated for them (controller_setup(scenario, generated_dir))"
            )
        offset = json.loads((Path(directory) / "eha_matrices.json").read_text(encoding="utf-8")).get(
            "gain_offset", 0.0
        )
        smc = setup.smc
        if not (
            np.array_equal(tree.F_tilde_max, smc.F_tilde_max)
            and np.array_equal(tree.G_tilde_max, smc.G_tilde_max)
            and float(offset) == float(smc.gain_offset)
        ):
            raise ValueError(
                f"{directory}: its compiled controller has other gain bounds (F_tilde_max, G_tilde_max, "
                "gain_offset) than the setup's; for controller.gain = 'certified' pass the tree of "
                "smcimm.sim.variant_trees.generate_variant(scenario)"
            )
        self._checked.add(key)

    def _run(self, controller: str, inputs, setup) -> dict[str, np.ndarray]:
        self._check_models(setup)
        library = self.library(setup.generated_dir)
        imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
        if getattr(inputs, "stuck", ()):
            stream = self.stream_class(
                controller,
                inputs.plant_coefficients,
                inputs.initial_state,
                imm,
                Tuning.from_setup(setup),
                generated_dir=setup.generated_dir,
                library=library,
            )
            return rollout_stuck(stream, inputs)
        return self.rollout_function(
            controller,
            inputs.desired,
            inputs.process_noise,
            inputs.measurement_noise,
            inputs.mode_index,
            inputs.plant_coefficients,
            inputs.initial_state,
            imm,
            Tuning.from_setup(setup),
            generated_dir=setup.generated_dir,
            library=library,
        )

    def measured_rollouts(self, inputs, setup, audits: dict, gain: np.ndarray, marks) -> dict | None:
        """Both controllers through the measured C rollout (:mod:`smcimm.sim.compiled.measured`):
        ``{controller: (outputs, measures)}``, outputs as :meth:`rollout_smc` / :meth:`rollout_smc_imm`
        return them; None where it does not apply (another precision, a non-integer mode sequence, a
        library without it, inputs with a stuck sensor), and the caller runs the rollouts and numpy's
        metrics."""
        mode = inputs.mode_index
        if self.precision != "double" or not np.issubdtype(mode.dtype, np.integer):
            return None
        if getattr(inputs, "stuck", ()):  # a stuck sensor's readings follow the loop: run block by block
            return None
        prepared = self._measured_setup(setup, inputs)
        if prepared is None:
            return None
        library, manifest, constants, states = prepared
        n = len(mode)
        sequences = (
            np.ascontiguousarray(inputs.desired, dtype=float),
            np.ascontiguousarray(inputs.process_noise, dtype=float),
            np.ascontiguousarray(inputs.measurement_noise, dtype=float),
            np.ascontiguousarray(mode, dtype=np.int64),
        )
        if sequences[0].shape != (n + 1, 3) or sequences[1].shape != (n, 3) or sequences[2].shape != (n, 3):
            raise ValueError(
                f"expected xd (N+1, 3), W, V (N, 3) for N = {n} modes; got {sequences[0].shape}, "
                f"{sequences[1].shape}, {sequences[2].shape}"
            )
        return {
            controller: measured_rollout(
                library,
                manifest,
                controller,
                states[controller],
                constants,
                sequences,
                audits[controller],
                gain,
                marks,
            )
            for controller in ("smc", "smc_imm")
        }

    def _measured_setup(self, setup, inputs) -> tuple | None:
        """(library, manifest, (tuning vector, table), initial states) of a setup, kept for the next seed
        (the same setup, plant table and initial state and estimate); None if the library has no
        measured rollout."""
        key = (
            inputs.plant_coefficients.tobytes(),
            inputs.initial_state.tobytes(),
            inputs.initial_estimate.tobytes(),
        )
        kept = self._prepared.get(setup)
        if kept is not None and kept[0] == key:
            return kept[1]
        self._check_models(setup)
        library = self.library(setup.generated_dir)
        if measured_function(library) is None:
            return None
        manifest = load_manifest(setup.generated_dir)
        table = np.ascontiguousarray(inputs.plant_coefficients, dtype=float)
        if table.shape != (manifest.n_modes, manifest.plant_coefficients):
            raise ValueError(
                f"plant_coefficients: expected shape ({manifest.n_modes}, {manifest.plant_coefficients}), "
                f"got {table.shape}"
            )
        constants = (tuning_vector(Tuning.from_setup(setup).values(manifest), manifest), table.reshape(-1))
        imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
        states = {c: closed_loop_state(manifest, c, inputs.initial_state, imm) for c in ("smc", "smc_imm")}
        if len(self._prepared) >= 8:
            self._prepared.pop(next(iter(self._prepared)))
        self._prepared[setup] = (key, (library, manifest, constants, states))
        return self._prepared[setup][1]

    def rollout_smc(self, inputs, setup) -> dict[str, np.ndarray]:
        """Standard SMC closed loop: keys ``x`` (N, 3), ``z`` (N, 3), ``u`` (N,)."""
        return self._run("smc", inputs, setup)

    def rollout_smc_imm(self, inputs, setup) -> dict[str, np.ndarray]:
        """SMC-IMM closed loop: keys ``x``, ``z``, ``u``, ``mu`` (N, r), ``skipped`` (N,) bool."""
        return self._run("smc_imm", inputs, setup)


def compiled_backend(policy: LibraryPolicy = LibraryPolicy()) -> CompiledBackend:
    """Factory for ``smcimm.sim.simulate.register_backend``: resolves (builds, unless ``policy.build`` is
    False) the library of the generated tree up front.

    Raises
    ------
    smcimm.errors.BackendUnavailableError
        If the library cannot be had (no compiler, compile error, missing generated sources, or, with
        ``policy.build`` False, not built).
    smcimm.io.generated_manifest.StaleGeneratedError
        generated/ is not generated from the current sources.
    """
    backend = CompiledBackend(policy=policy)
    backend.library()
    return backend
