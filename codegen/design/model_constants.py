"""The baked constants of the controller graphs: the model matrices of ``generated/eha_matrices.json``.

Its own module so that the graph modules (:mod:`codegen.design.controller_graph`,
:mod:`codegen.design.imm_graph`) both use it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from codegen.design.sx_algebra import dot as _dot

__all__ = ["ControllerConstants"]


@dataclass(frozen=True)
class ControllerConstants:
    """Baked constants of the controller graphs (from ``generated/eha_matrices.json``).

    Attributes
    ----------
    mode_names : tuple of str
    F : ndarray (r, 3, 3)
    G : ndarray (r, 3)
    C : ndarray (3,)
        Sliding surface.
    F_tilde_max : ndarray (3, 3)
    G_tilde_max : ndarray (3,)
    source_hash : str
    gain_offset : float, default 0
        Constant added to the uncertainty bound of (2.9)-(2.10) (the certified gain's terms that
        (2.9)-(2.10) lack, docs/stability.md); 0 for the paper's gain, which then emits no operation.
    """

    mode_names: tuple[str, ...]
    F: np.ndarray
    G: np.ndarray
    C: np.ndarray
    F_tilde_max: np.ndarray
    G_tilde_max: np.ndarray
    source_hash: str
    gain_offset: float = 0.0

    @property
    def n_modes(self) -> int:
        """Number of IMM modes r."""
        return len(self.mode_names)

    @classmethod
    def from_document(cls, document: Any) -> ControllerConstants:
        """Build from the matrices document (the dict of ``eha_matrices.json``) or an ``EHAMatrices``;
        ``gain_offset`` is 0 unless the document has one (a certified-gain variant's tree)."""
        if isinstance(document, dict):
            modes = document["modes"]
            names = tuple(m["name"] for m in modes)
            F = np.array([m["F"] for m in modes], dtype=float).reshape(len(names), 3, 3)
            G = np.array([m["G"] for m in modes], dtype=float).reshape(len(names), 3)
            return cls(
                names,
                F,
                G,
                np.asarray(document["sliding_surface"], float).reshape(3),
                np.asarray(document["F_tilde_max"], float).reshape(3, 3),
                np.asarray(document["G_tilde_max"], float).reshape(3),
                str(document["source_hash"]),
                gain_offset=float(document.get("gain_offset", 0.0)),
            )
        return cls(
            tuple(document.mode_names),
            np.asarray(document.F, float),
            np.asarray(document.G, float),
            np.asarray(document.sliding_surface, float),
            np.asarray(document.F_tilde_max, float),
            np.asarray(document.G_tilde_max, float),
            str(document.source_hash),
            gain_offset=float(getattr(document, "gain_offset", 0.0)),
        )

    def validate(self) -> None:
        """Raise ``ValueError`` if ``C G_i`` is zero in some mode or a bound is negative."""
        for name, g in zip(self.mode_names, self.G):
            if _dot(list(self.C), list(g)) == 0.0:
                raise ValueError(f"C G is zero in mode {name!r}: the SMC law (2.5) is undefined")
        if (self.F_tilde_max < 0).any() or (self.G_tilde_max < 0).any():
            raise ValueError("F_tilde_max and G_tilde_max must be elementwise non-negative")
        if not (np.isfinite(self.gain_offset) and self.gain_offset >= 0.0):
            raise ValueError(f"gain_offset must be finite and >= 0, got {self.gain_offset!r}")
