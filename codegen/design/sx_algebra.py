"""Scalar-level 3 x 3 linear algebra on lists of CasADi SX elements or Python floats.

The controller graphs (:mod:`codegen.design.controller_graph`) are built entry by entry with these, so that
exact zeros and ones of the baked-in constant matrices are folded away before CasADi sees them, symmetric
results are computed once per upper-triangle entry and mirrored, and the summation order is fixed (left to
right, the order numpy uses for length-3 vectors).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "is_const",
    "mul",
    "add",
    "dot",
    "matvec",
    "matmul",
    "sym_abt",
    "sym_add",
    "sym_quad",
    "sym_from_flat",
    "elements",
    "const",
]


def is_const(v: Any, value: float | None = None) -> bool:
    """``v`` is a Python/numpy number (equal to ``value`` if given), not an SX expression."""
    return isinstance(v, (int, float, np.floating)) and (value is None or float(v) == value)


def mul(a: Any, b: Any) -> Any:
    """``a * b``; an exact 0 gives 0.0 and an exact 1 the other factor, so no SX node is built."""
    if is_const(a, 0.0) or is_const(b, 0.0):
        return 0.0
    return b if is_const(a, 1.0) else a if is_const(b, 1.0) else a * b


def add(a: Any, b: Any) -> Any:
    """``a + b``; an exact 0 gives the other term."""
    return b if is_const(a, 0.0) else a if is_const(b, 0.0) else a + b


def dot(a: Sequence[Any], b: Sequence[Any]) -> Any:
    """Left-to-right sum of products (the order numpy uses for length-3 vectors)."""
    total: Any = 0.0
    for x, y in zip(a, b):
        total = add(total, mul(x, y))
    return total


def matvec(M: Sequence[Sequence[Any]], v: Sequence[Any]) -> list[Any]:
    """``M v`` (rows of M dotted with v)."""
    return [dot(row, v) for row in M]


def matmul(A: Sequence[Sequence[Any]], B: Sequence[Sequence[Any]]) -> list[list[Any]]:
    """``A B`` of 3 x 3 nested lists."""
    return [[dot(A[a], [B[k][c] for k in range(3)]) for c in range(3)] for a in range(3)]


def sym_abt(A: Sequence[Sequence[Any]], B: Sequence[Sequence[Any]]) -> list[list[Any]]:
    """``A B^T`` for a product known to be symmetric: upper triangle computed, lower mirrored."""
    out: list[list[Any]] = [[0.0] * 3 for _ in range(3)]
    for a in range(3):
        for c in range(a, 3):
            out[a][c] = out[c][a] = dot(A[a], B[c])
    return out


def sym_add(A: Sequence[Sequence[Any]], B: Sequence[Sequence[Any]]) -> list[list[Any]]:
    """``A + B`` of symmetric 3 x 3 matrices: upper triangles added (only they are read), mirrored."""
    out: list[list[Any]] = [[0.0] * 3 for _ in range(3)]
    for a in range(3):
        for c in range(a, 3):
            out[a][c] = out[c][a] = add(A[a][c], B[a][c])
    return out


def sym_quad(A: Sequence[Sequence[Any]], v: Sequence[Any]) -> Any:
    """``v^T A v`` for a symmetric 3 x 3 ``A`` (upper triangle read): the diagonal terms plus twice the
    off-diagonal ones, 18 operations instead of the 20 of ``v . (A v)``."""
    diagonal = dot([A[a][a] for a in range(3)], [mul(v[a], v[a]) for a in range(3)])
    off_diagonal = dot([A[0][1], A[0][2], A[1][2]], [mul(v[0], v[1]), mul(v[0], v[2]), mul(v[1], v[2])])
    return add(diagonal, mul(2.0, off_diagonal))


def sym_from_flat(v: Any, offset: int = 0) -> list[list[Any]]:
    """Symmetric 3x3 view of a row-major flat vector: the upper triangle is read."""
    return [[v[offset + 3 * min(a, c) + max(a, c)] for c in range(3)] for a in range(3)]


def elements(v: Any) -> list[Any]:
    """Elements of an SX column (or a Python sequence) as a list."""
    if isinstance(v, ca.SX):
        return [v[i] for i in range(v.numel())]
    return list(v)


def const(M: np.ndarray) -> list:
    """A numpy array as nested lists of Python floats (the constants the helpers above fold)."""
    return [const(m) for m in M] if M.ndim > 1 else [float(x) for x in M]
