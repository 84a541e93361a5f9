"""The CVaR linear programme (Rockafellar-Uryasev, App. B.4) and its dual, with cvxpy.

The LP and its dual against three references: :mod:`paper_repro.risk`, an independent sorted
tail mean, and Definition 1 read literally.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from paper_repro import risk
from paper_repro.theory.common import as_python


def cvar_primal_lp(z: np.ndarray, p: np.ndarray, alpha: float, solver: str = "HIGHS"):
    """``min_{eta,u} eta + sum_i p_i u_i / (1-alpha)`` s.t. ``u_i >= z_i - eta``, ``u_i >= 0``.

    Returns (optimal value, eta*).
    """
    import cvxpy as cp

    z = np.asarray(z, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    eta = cp.Variable()
    u = cp.Variable(z.size)
    prob = cp.Problem(cp.Minimize(eta + p @ u / (1 - alpha)), [u >= z - eta, u >= 0])
    prob.solve(solver=solver)
    if prob.status != "optimal":
        raise RuntimeError(f"CVaR primal LP status {prob.status}")
    return float(prob.value), float(eta.value)


def cvar_dual_lp(z: np.ndarray, p: np.ndarray, alpha: float, solver: str = "HIGHS"):
    """``max_q sum_i q_i z_i`` s.t. ``0 <= q_i <= p_i/(1-alpha)``, ``sum q = 1``.

    Returns (optimal value, q*) with q* of shape (n,).
    """
    import cvxpy as cp

    z = np.asarray(z, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    q = cp.Variable(z.size)
    prob = cp.Problem(cp.Maximize(z @ q), [q >= 0, q <= p / (1 - alpha), cp.sum(q) == 1])
    prob.solve(solver=solver)
    if prob.status != "optimal":
        raise RuntimeError(f"CVaR dual LP status {prob.status}")
    return float(prob.value), np.asarray(q.value, dtype=np.float64)


def _upper_var(z: np.ndarray, p: np.ndarray, alpha: float) -> float:
    """``VaR^+_alpha = inf{z : F(z) > alpha}``: the right end of the RU minimiser set."""
    order = np.argsort(z, kind="stable")
    zs, cdf = z[order], np.cumsum(p[order])
    idx = int(np.searchsorted(cdf, alpha + 1e-12, side="right"))
    return float(zs[min(idx, zs.size - 1)])


def upper_tail_mean(z: np.ndarray, p: np.ndarray, alpha: float) -> float:
    """Mean of the upper ``1 - alpha`` probability mass of Z, filled from the largest value down;
    the atom at the boundary contributes only the part of its mass that fits.

    This is CVaR as the mean of the alpha-tail distribution (Rockafellar & Uryasev 2002),
    computed by sorting, with no minimisation formula, so it is an independent reference for the
    LP (``risk.conditional_value_at_risk`` evaluates the minimisation formula itself).
    """
    z = np.asarray(z, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64) / np.sum(p)
    left, total = 1.0 - alpha, 0.0
    for i in np.argsort(-z, kind="stable"):
        take = min(float(p[i]), left)
        total += take * float(z[i])
        left -= take
        if left <= 1e-15:
            break
    return total / (1.0 - alpha)


def literal_cvar(z: np.ndarray, p: np.ndarray, alpha: float) -> float:
    """The paper's Definition 1 taken literally: ``E[Z | Z >= VaR_alpha(Z)]``, the whole atom at
    VaR included, so the tail can hold more than ``1 - alpha`` of the mass."""
    z = np.asarray(z, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64) / np.sum(p)
    mask = z >= risk.value_at_risk(z, alpha, p)
    return float(z[mask] @ p[mask] / p[mask].sum())


def check_cvar_lp(
    n_instances: int = 100,
    seed: int = 0,
    alphas: tuple[float, ...] = (0.05, 0.1, 0.25, 0.5, 0.75, 0.8, 0.9, 0.95, 0.99),
    max_atoms: int = 12,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The CVaR LP and its dual (cvxpy/HiGHS) against CVaR computed three other ways.

    References: ``risk.conditional_value_at_risk`` (the RU objective evaluated at eta = VaR, so
    agreement only shows that VaR minimises it), :func:`upper_tail_mean` (the mean of the top
    ``1 - alpha`` of the mass by sorting: the independent check of Appendix B.4's formula for
    CVaR as Rockafellar & Uryasev define it), and :func:`literal_cvar` (Definition 1 as printed,
    ``E[Z | Z >= VaR]``: the reading under which B.4's "equivalent" reformulation is claimed).

    Distributions: 1..``max_atoms`` values from the integers -3..3 (so ties are common), with
    uniform weights on even instances (``alpha * n`` often an integer: boundary cases) and
    Dirichlet weights on odd ones. Also checks that eta* lies in [VaR, VaR^+] and the dual
    q* puts ``p_i/(1-alpha)`` on values above VaR and none below.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(int(n_instances)):
        n = int(rng.integers(1, max_atoms + 1))
        z = rng.integers(-3, 4, size=n).astype(np.float64)
        p = np.full(n, 1.0 / n) if i % 2 == 0 else rng.dirichlet(np.ones(n))
        for alpha in alphas:
            ref = risk.conditional_value_at_risk(z, alpha, p)
            sorted_tail = upper_tail_mean(z, p, alpha)
            literal = literal_cvar(z, p, alpha)
            primal, eta = cvar_primal_lp(z, p, alpha)
            dual, q = cvar_dual_lp(z, p, alpha)
            var = risk.value_at_risk(z, alpha, p)
            var_plus = _upper_var(z, p, alpha)
            above, below = z > var + 1e-12, z < var - 1e-12
            q_err = max(
                float(np.abs(q[above] - p[above] / (1 - alpha)).max()) if above.any() else 0.0,
                float(np.abs(q[below]).max()) if below.any() else 0.0,
            )
            rows.append(
                {
                    "instance": i,
                    "n_atoms": n,
                    "n_distinct": int(np.unique(z).size),
                    "uniform_weights": i % 2 == 0,
                    "alpha": alpha,
                    "cvar_risk_py": ref,
                    "cvar_primal_lp": primal,
                    "cvar_dual_lp": dual,
                    "error_primal": abs(primal - ref),
                    "error_dual": abs(dual - ref),
                    "eta_star": eta,
                    "var": var,
                    "var_plus": var_plus,
                    "eta_in_minimiser_set": bool(var - 1e-7 <= eta <= var_plus + 1e-7),
                    "dual_q_error": q_err,
                    "lower_tail_mean_risk_py": risk.lower_tail_mean(z, alpha, p),
                    "cvar_sorted_tail_mean": sorted_tail,
                    "error_primal_vs_sorted": abs(primal - sorted_tail),
                    "error_dual_vs_sorted": abs(dual - sorted_tail),
                    "cvar_literal_definition": literal,
                    "lp_minus_literal": primal - literal,
                }
            )
    df = pd.DataFrame(rows)
    summary = {
        "check": "cvar_lp_dual",
        "n_instances": int(n_instances),
        "n_rows": len(df),
        "max_identity_error": float(
            df[["error_primal", "error_dual", "error_primal_vs_sorted", "error_dual_vs_sorted"]]
            .max()
            .max()
        ),
        "max_error_primal": float(df["error_primal"].max()),
        "max_error_primal_vs_sorted_tail_mean": float(df["error_primal_vs_sorted"].max()),
        "max_error_dual_vs_sorted_tail_mean": float(df["error_dual_vs_sorted"].max()),
        "note_risk_py": (
            "risk.conditional_value_at_risk is the RU objective at eta = VaR: agreement with the "
            "LP shows VaR is a minimiser, not that the RU minimum is CVaR; the sorted tail mean "
            "is the independent reference"
        ),
        "n_rows_literal_definition_differs": int((df["lp_minus_literal"].abs() > 1e-7).sum()),
        "n_rows_literal_above_lp": int((df["lp_minus_literal"] < -1e-7).sum()),
        "max_lp_minus_literal": float(df["lp_minus_literal"].max()),
        "max_error_dual": float(df["error_dual"].max()),
        "max_dual_q_error": float(df["dual_q_error"].max()),
        "n_eta_outside_minimiser_set": int((~df["eta_in_minimiser_set"]).sum()),
        "n_violations": int(
            (
                df[["error_primal", "error_dual", "error_primal_vs_sorted", "error_dual_vs_sorted"]]
                > 1e-7
            )
            .any(axis=1)
            .sum()
        ),
        "max_ratio": None,
        "smallest_constant": None,
        "paper_constant": None,
        "solver": "HIGHS via cvxpy",
    }
    return df, as_python(summary)
