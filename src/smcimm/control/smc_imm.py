"""SMC based on the IMM strategy, Section 4: the SMC law with mode-probability-weighted matrices.

Plain-numpy reference of the SMC-IMM law (4.1)-(4.2) of the paper. The law is exactly
the one of :func:`smcimm.control.smc.smc_control` (same code path, so a one-hot ``mu`` reproduces
the standard SMC of that mode bit for bit); only the model changes, to the IMM-weighted
``F_mu = sum_i mu_i F_i`` and ``G_mu = sum_i mu_i G_i``. The variable gain and boundary layer
(2.9)-(2.10) are unchanged: they bound the uncertainty of the model actually used.
"""

from __future__ import annotations

import numpy as np

from smcimm.control.smc import SMCConfig, sized_floats, smc_law

__all__ = ["mixed_model", "smc_imm_control"]


def mixed_model(mu, F, G) -> tuple[np.ndarray, np.ndarray]:
    """Probability-weighted model of Section 4 (below (4.2)).

    Parameters
    ----------
    mu : array_like, shape (r,)
        Mode probabilities mu_k from the IMM (3.7), >= 0, summing to 1.
    F : array_like, shape (r, n, n)
        Mode system matrices F_1..F_r.
    G : array_like, shape (r, n)
        Mode input matrices G_1..G_r [state units per input unit].

    Returns
    -------
    F_mu : ndarray, shape (n, n)
        sum_i mu_i F_i.
    G_mu : ndarray, shape (n,)
        sum_i mu_i G_i.
    """
    mu = np.asarray(mu, dtype=float)
    F = np.asarray(F, dtype=float)
    r, n = F.shape[0], F.shape[-1]
    # A one-hot mu gives F_i exactly: 1 * F_i + 0 * F_j is exact in IEEE arithmetic.
    F_mu = (mu @ F.reshape(r, n * n)).reshape(n, n)
    return F_mu, mu @ np.asarray(G, dtype=float)


def smc_imm_control(y, xd_k, xd_next, mu, F, G, config: SMCConfig) -> float:
    """SMC-IMM input ``u_k`` of (4.1)-(4.2) with (2.9)-(2.10).

    Parameters
    ----------
    y : array_like, shape (n,)
        State the controller acts on: the held measurement (H = I) or the IMM's combined estimate
        (3.9) [state units]; with partial measurement it is always the estimate.
    xd_k : array_like, shape (n,)
        Desired state x_{d,k}.
    xd_next : array_like, shape (n,)
        Desired state x_{d,k+1}.
    mu : array_like, shape (r,)
        Mode probabilities used at step k (closed-loop ordering of :mod:`smcimm.sim.simulate`: mu[k] from the
        IMM cycle with z_k; mu[0] = mu0).
    F : array_like, shape (r, n, n)
        Mode system matrices.
    G : array_like, shape (r, n)
        Mode input matrices.
    config : SMCConfig

    Returns
    -------
    float
        u_k [input units], finite and within ``[-u_max, u_max]``.

    Raises
    ------
    ValueError
        If ``C @ G_mu`` is zero or not finite, or a vector is not sized n.
    """
    F_mu, G_mu = mixed_model(mu, F, G)  # Section 4
    if F_mu.shape != (len(config.C_floats),) * 2:
        raise ValueError(
            f"F: expected shape (r, {len(config.C_floats)}, {len(config.C_floats)}), got {np.shape(F)}"
        )
    y, xd_k, xd_next = (
        sized_floats(y, "y", config),
        sized_floats(xd_k, "xd_k", config),
        sized_floats(xd_next, "xd_next", config),
    )
    return smc_law(y, xd_k, xd_next, F_mu, G_mu, config)  # (4.1)-(4.2)
