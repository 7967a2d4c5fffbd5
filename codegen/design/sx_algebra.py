"""Scalar-level linear algebra on lists of CasADi SX elements or Python floats: 3 x 3 products, and an
unrolled LDL^T factorisation and solve of a symmetric positive definite m x m matrix (any m).

The controller graphs (:mod:`codegen.design.controller_graph`) are built entry by entry with these, so that
exact zeros and ones of the baked-in constant matrices are folded away before CasADi sees them, symmetric
results are computed once per upper-triangle entry and mirrored, and the summation order is fixed (left to
right, the order numpy uses for length-3 vectors).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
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
    "reciprocal",
    "times_reciprocal",
    "LDLFactor",
    "ldl_factor",
    "ldl_solve",
    "ldl_quad",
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


def _sub(a: Any, b: Any) -> Any:
    """``a - b``; an exact 0 subtrahend gives ``a``."""
    return a if is_const(b, 0.0) else a - b


def _floored(a: Any, b: Any) -> Any:
    """``a`` where ``a > b``, else ``b`` (so ``b`` for a NaN ``a``): one compare and select, folded for two
    Python numbers (C99 ``fmax``'s value but for the sign of a zero tie, without its NaN tests)."""
    return max(float(a), float(b)) if is_const(a) and is_const(b) else ca.if_else(a > b, a, b)


def reciprocal(v: Any) -> Any:
    """``1 / v``: folded for a Python number; for an SX value ``(2 / v) * 0.5``, which is ``1 / v``
    exactly (scaling by powers of two; for ``2^-126 < |v| < 2^126`` in single, wider in double).

    CasADi rewrites a product ``a * (1/y)`` by its reciprocal node as ``a / y``, when the product is
    built and again when the function's common subexpressions are merged, which would bring back one
    division per use. ``2 / v`` is a division node of another kind, which it leaves in products: one
    division and one product for the reciprocal, then a product per use.
    """
    return 1.0 / float(v) if is_const(v) else (2.0 / v) * 0.5


def times_reciprocal(a: Any, inv: Any) -> Any:
    """``a * inv`` for ``inv`` from :func:`reciprocal`: a product (exact 0 and 1 folded)."""
    return mul(a, inv)


@dataclass(frozen=True)
class LDLFactor:
    """``S = L D L^T`` of a symmetric m x m matrix, unrolled.

    Attributes
    ----------
    lower : list of list
        Strictly lower entries of the unit lower-triangular ``L``: ``lower[i][k]`` for ``k < i`` (row i
        has i entries).
    pivots : list
        ``D``'s diagonal, length m (``det S = prod pivots``).
    inverse_pivots : list
        ``1 / pivots``: the factorisation's only divisions, m of them.
    """

    lower: list[list[Any]]
    pivots: list[Any]
    inverse_pivots: list[Any]

    @property
    def determinant(self) -> Any:
        """``det S``, the product of the pivots (left to right)."""
        total: Any = 1.0
        for d in self.pivots:
            total = mul(total, d)
        return total


def ldl_factor(S: Sequence[Sequence[Any]], pivot_floor: Sequence[Any] | None = None) -> LDLFactor:
    """Unrolled ``S = L D L^T`` (no pivoting) of a symmetric matrix of any size m; the upper triangle of
    ``S`` is read.

    Column by column: ``w_ik = L_ik d_k`` (the unscaled column), ``d_j = S_jj - sum_{k<j} L_jk w_jk``,
    ``w_ij = S_ji - sum_{k<j} L_ik w_jk`` and ``L_ij = w_ij / d_j``, the division as one reciprocal of
    the pivot and a product per entry (m divisions in all, no square root). Valid for positive definite
    ``S`` (every pivot > 0); a pivot <= 0 or NaN shows an ``S`` that rounding left indefinite, and the
    callers test the pivots' product.

    ``pivot_floor`` (length m), if given, are lower bounds of the exact pivots: the reciprocals are
    those of ``d_j`` floored at ``floor_j`` (a NaN ``d_j`` too; ``pivots`` stay the computed ``d_j``).
    For ``S = P + R`` with P
    positive semi-definite, R's own pivots are such bounds (the j-th pivot is ``1 / [(S_1..j)^-1]_jj``
    and ``S >= R`` in the Loewner order), so the floor changes nothing in exact arithmetic; where
    rounding has destroyed S's smaller pivots (cond(S) beyond the precision) it keeps the
    reciprocals finite, so that no 0 or negative pivot turns the solve into inf or NaN.
    """
    m = len(S)
    lower: list[list[Any]] = [[] for _ in range(m)]
    unscaled: list[list[Any]] = [[] for _ in range(m)]  # w_ik = L_ik d_k, k < i
    pivots: list[Any] = []
    inverse: list[Any] = []
    for j in range(m):
        d = S[j][j]
        for k in range(j):
            d = _sub(d, mul(lower[j][k], unscaled[j][k]))
        pivots.append(d)
        inverse.append(reciprocal(d if pivot_floor is None else _floored(d, pivot_floor[j])))
        for i in range(j + 1, m):
            w = S[min(i, j)][max(i, j)]
            for k in range(j):
                w = _sub(w, mul(lower[i][k], unscaled[j][k]))
            unscaled[i].append(w)
            lower[i].append(times_reciprocal(w, inverse[j]))
    return LDLFactor(lower, pivots, inverse)


def _forward(factor: LDLFactor, b: Sequence[Any]) -> list[Any]:
    """``z = L^-1 b`` (unit lower triangular, forward substitution)."""
    z: list[Any] = []
    for i, v in enumerate(b):
        for k in range(i):
            v = _sub(v, mul(factor.lower[i][k], z[k]))
        z.append(v)
    return z


def ldl_solve(factor: LDLFactor, b: Sequence[Any]) -> list[Any]:
    """``S^-1 b`` from :func:`ldl_factor`: forward substitution, the reciprocals of the pivots, back
    substitution (m^2 products, no division)."""
    m = len(b)
    z = [times_reciprocal(v, inv) for v, inv in zip(_forward(factor, b), factor.inverse_pivots)]
    x: list[Any] = [0.0] * m
    for i in reversed(range(m)):
        v = z[i]
        for k in range(i + 1, m):
            v = _sub(v, mul(factor.lower[k][i], x[k]))
        x[i] = v
    return x


def ldl_quad(factor: LDLFactor, b: Sequence[Any]) -> Any:
    """``b^T S^-1 b = sum_i z_i^2 / d_i`` with ``z = L^-1 b``: a sum of terms >= 0 for positive pivots
    (no cancellation), the reciprocals of the pivots as products."""
    total: Any = 0.0
    for v, inv in zip(_forward(factor, b), factor.inverse_pivots):
        total = add(total, times_reciprocal(mul(v, v), inv))
    return total
