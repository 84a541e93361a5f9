"""Theorem 3 (Sec. 4.1, App. B.2): -CVaR_alpha(-D) <= -CVaR_alpha(-V(s_0)).

Exact finite-horizon return distributions of small MDPs, Definition 1 read literally and in
the Rockafellar-Uryasev form, a one-step counterexample to the literal reading, and a Monte
Carlo check with bootstrap intervals.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from paper_repro import risk
from paper_repro import tabular as tab
from paper_repro.theory.common import BOUND_TOL, as_python, finite_horizon_instance


def literal_lower_tail_mean(values: np.ndarray, alpha: float, probs: np.ndarray) -> float:
    """The paper's Definition 1 taken literally for ``Z = -D``: ``E[D | D <= -VaR_alpha(-D)]``.

    Unlike :func:`paper_repro.risk.lower_tail_mean` (Rockafellar-Uryasev), this keeps the whole
    atom at the quantile, so on distributions with atoms the tail can hold more than
    ``1 - alpha`` of the mass.
    """
    v = np.asarray(values, dtype=np.float64)
    p = np.asarray(probs, dtype=np.float64)
    thr = risk.lower_tail_var(v, alpha, p)
    mask = v <= thr
    return float(v[mask] @ p[mask] / p[mask].sum())


def literal_definition_counterexample() -> tuple[tab.TabularMDP, np.ndarray, int, float]:
    """A one-step MDP where Theorem 3 fails if CVaR is Definition 1 taken literally.

    Two equally likely start states; from state 0 the policy gets -1 w.p. 0.1 and 0 w.p. 0.9,
    from state 1 it gets 0 w.p. 0.9 and +1 w.p. 0.1. With alpha = 0.6 (lower tail of mass 0.4)
    the literal tail of D contains the whole atom at 0 (mass 0.95) while the literal tail of
    V(s_0) is the single atom V = -0.1. The Rockafellar-Uryasev values obey the theorem.
    Returns (mdp, pi, horizon, alpha).
    """
    P = np.zeros((2, 2, 2))
    P[:, :, 0] = 1.0
    R = np.array([[-1.0, 0.0], [0.0, 1.0]])
    pi = np.array([[0.1, 0.9], [0.9, 0.1]])
    return tab.TabularMDP(P, R, 0.9, np.array([0.5, 0.5])), pi, 1, 0.6


def cvar_return_vs_value(
    mdp: tab.TabularMDP, pi: np.ndarray, horizon: int, alpha: float
) -> dict[str, Any]:
    """Both sides of Theorem 3 for one instance, with consistent finite-horizon discounting.

    ``D = sum_{t<H} gamma^t r_t`` (exact distribution) and ``V(s_0) = V_H(s_0)``,
    ``s_0 ~ mu``: the random variable ``E[D | s_0]``. Also the mismatched comparison against
    the infinite-horizon ``V`` (a different quantity; reported only to show it is not the
    theorem) and the literal Definition-1 values.
    """
    vals, probs = tab.return_distribution(mdp, pi, horizon)
    VH = tab.finite_horizon_values(mdp, pi, horizon)
    Vinf, _ = tab.evaluate_policy(mdp, pi)
    ltm_D = risk.lower_tail_mean(vals, alpha, probs)
    ltm_V = risk.lower_tail_mean(VH, alpha, mdp.mu)
    lit_D = literal_lower_tail_mean(vals, alpha, probs)
    lit_V = literal_lower_tail_mean(VH, alpha, mdp.mu)
    ltm_Vinf = risk.lower_tail_mean(Vinf, alpha, mdp.mu)
    return {
        "alpha": float(alpha),
        "horizon": int(horizon),
        "n_atoms_D": int(vals.size),
        "mean_D": float(vals @ probs),
        "J_H": float(mdp.mu @ VH),
        "identity_error": abs(float(vals @ probs) - float(mdp.mu @ VH)),
        "lower_tail_D": ltm_D,
        "lower_tail_V": ltm_V,
        "gap": ltm_V - ltm_D,
        "min_D": float(vals.min()),
        "min_V": float(VH[mdp.mu > 0].min()),
        "literal_lower_tail_D": lit_D,
        "literal_lower_tail_V": lit_V,
        "lower_tail_V_infinite_horizon": ltm_Vinf,
    }


def check_theorem3(
    n_instances: int = 60,
    seed: int = 0,
    n_states: tuple[int, int] = (2, 4),
    n_actions: tuple[int, int] = (2, 3),
    horizons: tuple[int, ...] = (2, 3, 4),
    gammas: tuple[float, ...] = (0.5, 0.9, 0.99),
    alphas: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99),
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Theorem 3 on random finite-horizon instances (exact return distributions).

    Half of the instances use rewards on a 3-level grid {-1, 0, 1} and peaked transitions, so the
    return distribution has large atoms (where the definition of CVaR matters). One row per
    (instance, alpha). ``max_ratio`` / ``smallest_constant`` are not meaningful for an
    inequality between two risk values and are reported as the largest violation amount
    (``max_violation``; <= 0 means none).
    """
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(int(n_instances)):
        mdp, S, A, H, gamma, atoms = finite_horizon_instance(
            rng, i, n_states, n_actions, horizons, gammas, atom_concentration=0.5
        )
        pi = tab.random_policy(S, A, rng, concentration=0.5 if atoms else 1.0)
        for alpha in alphas:
            out = cvar_return_vs_value(mdp, pi, H, alpha)
            rows.append(
                {
                    "instance": i,
                    "n_states": S,
                    "n_actions": A,
                    "gamma": gamma,
                    "discrete_rewards": atoms,
                    **out,
                }
            )
    df = pd.DataFrame(rows)
    df["violates"] = df["lower_tail_D"] > df["lower_tail_V"] + BOUND_TOL
    df["violates_literal"] = df["literal_lower_tail_D"] > df["literal_lower_tail_V"] + BOUND_TOL
    df["violates_mismatched_horizon"] = (
        df["lower_tail_D"] > df["lower_tail_V_infinite_horizon"] + BOUND_TOL
    )
    m, p, H, a = literal_definition_counterexample()
    ce = cvar_return_vs_value(m, p, H, a)
    summary = {
        "check": "theorem3_cvar_return_vs_value",
        "n_instances": int(n_instances),
        "n_rows": len(df),
        "max_identity_error": float(df["identity_error"].max()),
        "n_violations": int(df["violates"].sum()),
        "max_violation": float((df["lower_tail_D"] - df["lower_tail_V"]).max()),
        "min_gap": float(df["gap"].min()),
        "median_gap": float(df["gap"].median()),
        "max_ratio": None,
        "smallest_constant": None,
        "paper_constant": None,
        "n_violations_literal_definition": int(df["violates_literal"].sum()),
        "n_violations_mismatched_infinite_horizon_V": int(df["violates_mismatched_horizon"].sum()),
        "literal_counterexample": {
            "alpha": a,
            "lower_tail_D": ce["lower_tail_D"],
            "lower_tail_V": ce["lower_tail_V"],
            "literal_lower_tail_D": ce["literal_lower_tail_D"],
            "literal_lower_tail_V": ce["literal_lower_tail_V"],
        },
    }
    return df, as_python(summary)


def theorem3_monte_carlo(
    mdp: tab.TabularMDP,
    pi: np.ndarray,
    horizon: int,
    alpha: float,
    n_samples: int,
    rng: np.random.Generator,
    n_boot: int = 200,
    level: float = 0.95,
) -> dict[str, float]:
    """Monte Carlo estimate of ``-CVaR_alpha(-D)`` from ``n_samples`` trajectories with a
    percentile-bootstrap confidence interval, next to the exact value and ``-CVaR_alpha(-V)``."""
    D = tab.sample_returns(mdp, pi, horizon, n_samples, rng)
    est = risk.lower_tail_mean(D, alpha)
    boots = np.array(
        [risk.lower_tail_mean(rng.choice(D, size=D.size), alpha) for _ in range(int(n_boot))]
    )
    lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    exact = cvar_return_vs_value(mdp, pi, horizon, alpha)
    return {
        "alpha": float(alpha),
        "n_samples": int(n_samples),
        "mc_lower_tail_D": float(est),
        "ci_low": float(lo),
        "ci_high": float(hi),
        "exact_lower_tail_D": exact["lower_tail_D"],
        "exact_lower_tail_V": exact["lower_tail_V"],
    }
