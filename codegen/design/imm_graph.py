"""CasADi SX graph of one IMM cycle (3.1)-(3.9): mixing, mode-matched Kalman filters with H = I,
likelihoods and mode probabilities, and the combined estimate.

Part of :mod:`codegen.design.controller_graph` (data layout and NaN policy are described there), written
from the paper, independently of the numpy reference (``smcimm.control`` is never imported here).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca

from codegen.design.model_constants import ControllerConstants
from codegen.design.sx_algebra import add as _add
from codegen.design.sx_algebra import const as _const
from codegen.design.sx_algebra import dot as _dot
from codegen.design.sx_algebra import is_const as _is_const
from codegen.design.sx_algebra import ldl_factor as _ldl_factor
from codegen.design.sx_algebra import ldl_quad as _ldl_quad
from codegen.design.sx_algebra import ldl_solve as _ldl_solve
from codegen.design.sx_algebra import matmul as _matmul
from codegen.design.sx_algebra import matvec as _matvec
from codegen.design.sx_algebra import mul as _mul
from codegen.design.sx_algebra import reciprocal as _reciprocal
from codegen.design.sx_algebra import sym_abt as _sym_abt
from codegen.design.sx_algebra import sym_add as _sym_add
from codegen.design.sx_algebra import sym_from_flat as _sym_from_flat
from codegen.design.sx_algebra import times_reciprocal as _times_reciprocal

__all__ = ["imm_cycle", "combined_estimate"]


def _mix(mu: list[Any], xs: list[list[Any]], Ps: list[list[list[Any]]], Pi: list[list[Any]]):
    """Mixing (3.1)-(3.4): ``cbar``, mixed estimates and covariances.

    The spread term of (3.4) is evaluated about mode 0's estimate: with ``dx_i = x_i - x_0`` and
    ``delta_j = sum_i mu_ij dx_i`` (so ``x0_j = x_0 + delta_j``),
    ``sum_i mu_ij (x_i - x0_j)(x_i - x0_j)^T = sum_i mu_ij dx_i dx_i^T - delta_j delta_j^T``
    (an identity because ``sum_i mu_ij = 1``). ``M_i = P_i + dx_i dx_i^T`` is then formed once per mode
    instead of once per pair, and no large values cancel (the ``dx`` are estimate differences). The same
    identity gives ``sum_i mu_ij M_i = M_0 + sum_{i>0} mu_ij (M_i - M_0)`` (``M_0 = P_0``): the differences
    are formed once, and each mixed covariance needs r - 1 weights, not r.
    """
    r = len(mu)
    dx = [[0.0] * 3] + [[xs[i][a] - xs[0][a] for a in range(3)] for i in range(1, r)]
    M = [_sym_add(Ps[i], _sym_abt([[v] for v in dx[i]], [[v] for v in dx[i]])) for i in range(r)]
    dM = [[[M[i][a][c] - M[0][a][c] for c in range(3)] for a in range(3)] for i in range(1, r)]
    cbar, x0, P0 = [], [], []
    for j in range(r):
        terms = [_mul(Pi[i][j], mu[i]) for i in range(r)]
        cj = _dot([1.0] * r, terms)  # (3.2)
        # (3.1). cbar_j = 0 is possible only with mu_floor = 0 and a sparse transition (a mode with
        # zero prior probability), where 0/0 would make mu, xhat and mode j's filter NaN for good. As in
        # the reference, that filter mixes with the unconditional mu instead (its weight in (3.7) is 0).
        # One reciprocal of cbar_j for its r - 1 weights.
        inv_cj = _reciprocal(cj)
        w = [ca.if_else(cj > 0.0, _times_reciprocal(terms[i], inv_cj), mu[i]) for i in range(1, r)]  # mu_ij
        delta = [_dot(w, [dx[i][a] for i in range(1, r)]) for a in range(3)]
        x0.append([xs[0][a] + delta[a] for a in range(3)])  # (3.3)
        spread = _sym_abt([[v] for v in delta], [[v] for v in delta])
        P0.append(
            [
                [_add(M[0][a][c], _dot(w, [d[a][c] for d in dM])) - spread[a][c] for c in range(3)]
                for a in range(3)
            ]
        )  # (3.4)
        cbar.append(cj)
    return cbar, x0, P0


def _update(xp, Pp, y, R, R_pivots=None):
    """Kalman update with H = I; returns ``(x, P, q, det S)``.

    ``S = Pp + R`` (m x m, m measured states) is factorised once, ``S = L D L^T``
    (:func:`codegen.design.sx_algebra.ldl_factor`, generic in m): m reciprocals of its pivots are the
    update's only divisions, each of its pivot floored at R's (``R_pivots``, lower bounds of S's).
    The gain ``K = Pp S^-1 = I - R S^-1`` (``S - Pp = R``), the rows of ``R S^-1`` (``S^-1 R_c``, both
    symmetric) by forward and back substitution; ``q = nu^T S^-1 nu = sum_i z_i^2 / d_i`` with
    ``L z = nu``; ``det S`` the product of the pivots. ``P = K R``, which equals ``(I - K) Pp`` for H = I
    and, unlike it, has no cancellation when ``K -> I`` (``Pp >> R``); its upper triangle is computed
    and mirrored. Where rounding has destroyed S (cond(S) beyond the precision, after an accepted
    glitch), ``I - R S^-1`` stays bounded and P near R, where ``Pp S^-1`` left a covariance with negative
    eigenvalues that grew to NaN (and so did ``R - (R S^-1) R`` for P:
    ``tests/control/test_robustness.py::test_largest_allowed_z_limit_accepts_glitches_without_poisoning``).
    """
    m = len(xp)
    S = _sym_add(Pp, R)
    factor = _ldl_factor(S, R_pivots)
    RS = [_ldl_solve(factor, [R[c][a] for a in range(m)]) for c in range(m)]
    K = [[(1.0 if a == c else 0.0) - RS[c][a] for a in range(m)] for c in range(m)]
    nu = [y[i] - xp[i] for i in range(m)]
    x = [xp[i] + _dot(K[i], nu) for i in range(m)]
    return x, _sym_abt(K, R), _ldl_quad(factor, nu), factor.determinant


def _select(condition: Any, x: list[Any], P: list[list[Any]], xp: list[Any], Pp: list[list[Any]]):
    """``(x, P)`` where ``condition``, else ``(xp, Pp)``, entry by entry (upper triangle, mirrored)."""
    chosen_P = [[0.0] * 3 for _ in range(3)]
    for a in range(3):
        for c in range(a, 3):
            chosen_P[a][c] = chosen_P[c][a] = ca.if_else(condition, P[a][c], Pp[a][c])
    return [ca.if_else(condition, x[a], xp[a]) for a in range(3)], chosen_P


def imm_cycle(
    model: ControllerConstants,
    mu: Any,
    xs: Any,
    Ps: Any,
    u_prev: Any,
    y: Sequence[Any],
    all_finite: Any,
    tun: dict[str, list[Any]],
):
    """One IMM cycle (3.1)-(3.8) with mode-matched Kalman filters; returns ``(mu, xs, Ps)`` as lists.

    Likelihoods (3.5)-(3.6) without a ``log``: ``cbar_j Lambda_j`` is proportional to
    ``cbar_j / sqrt(det S_j) * exp(-(q_j - q_min) / 2)`` (log-sum-exp shift of the exponents by the
    smallest innovation distance ``q_min``); the reference computes the same in the log domain.

    ``all_finite`` is a graph value (the step for any z: each filter's ``(x, P)`` is the update where it
    is 1 and the prediction, the skip branch, where it is 0, selected entry by entry), or the
    constant 1.0 (update only) or 0.0 (prediction only) of the specialised steps of
    :data:`codegen.design.controller_graph.MEASUREMENTS`. The specialised graphs are the two branches of the
    selection, so for such a measurement they give exactly the numbers of that step (tested bitwise).
    """
    r = model.n_modes
    Pi = [tun["transition"][r * i : r * (i + 1)] for i in range(r)]
    Q, R = _sym_from_flat(tun["Q"]), _sym_from_flat(tun["R"])
    cbar, x0, P0 = _mix(
        [mu[j] for j in range(r)],
        [[xs[3 * j + a] for a in range(3)] for j in range(r)],
        [_sym_from_flat(Ps, 9 * j) for j in range(r)],
        Pi,
    )
    xs_new, Ps_new, prefactor, q = [], [], [], []
    skip_only = _is_const(all_finite, 0.0)
    # R's LDL^T pivots, once per step: lower bounds of every S_j's (S_j = Pp_j + R, see _update).
    R_pivots = None if skip_only else _ldl_factor(R).pivots
    for j in range(r):
        F = _const(model.F[j])
        xp = [_add(v, _mul(float(model.G[j][a]), u_prev)) for a, v in enumerate(_matvec(F, x0[j]))]
        Pp = _sym_add(_sym_abt(_matmul(F, P0[j]), F), Q)  # KF prediction
        if skip_only:
            xs_new.append(xp)
            Ps_new.append(Pp)
            continue
        x, P, q_j, det = _update(xp, Pp, y, R, R_pivots)
        if not _is_const(all_finite, 1.0):
            x, P = _select(all_finite, x, P, xp, Pp)
        xs_new.append(x)
        Ps_new.append(P)
        # cbar_j / sqrt|S_j|: at most cbar_j / sqrt(DBL_TRUE_MIN) ~ 4.5e161 in double and
        # 1 / sqrt(FLT_TRUE_MIN) ~ 2.7e22 in the single-precision kernels (both finite), so it needs no
        # log; the embedded single API also bounds det R below (SMCIMM_MIN_DET_R). It is
        # not finite only where cond(S_j) exceeds float64 (max Pp > ~1e10 lambda_min(R); the reference
        # switches to whitened eigen-coordinates there) and rounding makes det S_j (the product of
        # the pivots) <= 0 (NaN) or 0 (inf): such a mode gets likelihood 0 and takes no part in the
        # shift below, nor does a mode with cbar_j = 0 (possible only with mu_floor = 0).
        rho = cbar[j] / ca.sqrt(det)
        # 0 < rho < inf in one comparison: |rho| - rho is 0 for a finite rho >= 0 (2|rho| > rho for a
        # negative one) and NaN for an infinite or NaN one, and rho > 0 fails for rho = 0 and NaN.
        valid = (ca.fabs(rho) - rho) < rho
        prefactor.append(rho)
        q.append(ca.if_else(valid, q_j, ca.inf))
    floor = tun["mu_floor"][0]
    if skip_only:
        return _normalised([ca.fmax(c, floor) for c in cbar]), xs_new, Ps_new
    # Log-sum-exp on the exponents of (3.6): Lambda_j cbar_j is proportional to
    # prefactor_j exp(-(q_j - q_min) / 2), whose largest exponential factor is exactly 1, so neither
    # underflow (innovations of 1e6 standard deviations) nor overflow can make every term 0 or inf.
    # The constant (2 pi)^(-3/2) cancels in (3.7)-(3.8).
    q_min = q[0]
    for v in q[1:]:
        q_min = ca.fmin(q_min, v)
    # A valid mode's term is finite and >= 0 (rho <= 4.5e161, exp <= 1). A mode without a usable
    # likelihood (rho = 0, inf or NaN) has q_j = inf: its term is rho exp(-inf), 0 or (inf 0 =) NaN,
    # when some q_j is finite, and every term is rho exp(inf - inf) = NaN when none is. fmax, which
    # ignores a NaN, makes each NaN 0: the same terms as selecting 0 for a non-finite term, up to the
    # sign of a zero.
    terms = [ca.fmax(prefactor[j] * ca.exp(-0.5 * (q[j] - q_min)), 0.0) for j in range(r)]
    total = _dot([1.0] * r, terms)
    # Markov prediction cbar when skipped, or when no mode has a usable likelihood (total = 0).
    use = total > 0.0 if _is_const(all_finite, 1.0) else ca.logic_and(all_finite, total > 0.0)
    inv_total = _reciprocal(total)
    # (3.7)-(3.8)
    mu_pre = [ca.if_else(use, _times_reciprocal(terms[j], inv_total), cbar[j]) for j in range(r)]
    return _normalised([ca.fmax(m, floor) for m in mu_pre]), xs_new, Ps_new


def _normalised(values: list[Any]) -> list[Any]:
    """``values / sum(values)``: the renormalisation after the floor of ``mu`` (one reciprocal)."""
    inv_total = _reciprocal(_dot([1.0] * len(values), values))
    return [_times_reciprocal(v, inv_total) for v in values]


def combined_estimate(mu: Sequence[Any], xs: Sequence[Sequence[Any]]) -> list[Any]:
    """(3.9): ``sum_j mu_j x_j``."""
    return [_dot(mu, [x[a] for x in xs]) for a in range(3)]
