"""Appendix B.5: the three gradients of the Lagrangian L(theta, eta, lambda).

The paper's eta, theta and lambda gradients against finite differences on an exactly
enumerable softmax policy, away from and at the kinks of (eta - D)^+.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from paper_repro import risk
from paper_repro import tabular as tab
from paper_repro.theory.common import as_python


def lagrangian(
    theta: np.ndarray,
    eta: float,
    lam: float,
    mdp: tab.TabularMDP,
    horizon: int,
    alpha: float,
    beta: float,
) -> float:
    """``L = -J + lam (E[(eta - D)^+]/(1-alpha) - eta + beta)`` for a softmax policy, exact over
    the enumerated trajectories (finite horizon, ``J = E[D]``)."""
    tr = tab.enumerate_trajectories(mdp, tab.softmax_policy(theta), horizon)
    J = float(tr.probs @ tr.returns)
    tail = float(tr.probs @ np.maximum(eta - tr.returns, 0.0))
    return -J + lam * (tail / (1 - alpha) - eta + beta)


def lagrangian_gradients_paper(
    theta: np.ndarray,
    eta: float,
    lam: float,
    mdp: tab.TabularMDP,
    horizon: int,
    alpha: float,
    beta: float,
) -> tuple[float, np.ndarray, float]:
    """The three gradients of Appendix B.5, exact expectations over all trajectories.

    * ``dL/deta = lam/(1-alpha) E[1{eta >= D}] - lam`` (the paper's q = 1 choice at kinks);
    * ``dL/dtheta = -E[grad log P_theta(xi) (D - lam/(1-alpha) (eta - D)^+)]``, with
      ``grad log P_theta(xi) = sum_t (e_{s_t, a_t} - e_{s_t} pi(.|s_t))`` for tabular softmax;
    * ``dL/dlam = E[(eta - D)^+]/(1-alpha) + beta - eta``.

    Returns (d_eta, d_theta with shape (S, A), d_lambda).
    """
    pi = tab.softmax_policy(theta)
    tr = tab.enumerate_trajectories(mdp, pi, horizon)
    S, A = theta.shape
    N, H = tr.states.shape
    score = np.zeros((N, S, A))
    rows = np.arange(N)
    for t in range(H):
        s, a = tr.states[:, t], tr.actions[:, t]
        score[rows, s, :] -= pi[s]
        score[rows, s, a] += 1.0
    hinge = np.maximum(eta - tr.returns, 0.0)
    d_eta = lam / (1 - alpha) * float(tr.probs @ (tr.returns <= eta)) - lam
    weight = tr.probs * (tr.returns - lam / (1 - alpha) * hinge)
    d_theta = -np.einsum("n,nsa->sa", weight, score)
    d_lam = float(tr.probs @ hinge) / (1 - alpha) + beta - eta
    return d_eta, d_theta, d_lam


def check_lagrangian_gradients(
    n_instances: int = 20,
    seed: int = 0,
    n_states: int = 2,
    n_actions: int = 2,
    horizon: int = 3,
    alphas: tuple[float, ...] = (0.5, 0.8, 0.9),
    lambdas: tuple[float, ...] = (0.5, 2.0),
    h: float = 1e-6,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Appendix B.5 gradients against central finite differences of the exact Lagrangian.

    Per instance: random MDP, random ``theta`` (S, A), ``beta`` random; per (alpha, lambda) two
    ``eta`` points at the midpoint between consecutive atoms of D next to VaR (away from kinks:
    the kink distance is reported and must exceed ``100 h``), plus one ``eta`` exactly at an atom
    where the paper's ``q = 1`` gradient is compared with the one-sided differences.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(int(n_instances)):
        gamma = float(rng.choice([0.5, 0.9, 0.99]))
        mdp = tab.random_mdp(n_states, n_actions, gamma, rng)
        theta = rng.normal(size=(n_states, n_actions))
        beta = float(rng.uniform(-1, 1))
        tr = tab.enumerate_trajectories(mdp, tab.softmax_policy(theta), horizon)
        atoms = np.unique(np.round(tr.returns, 12))
        for alpha in alphas:
            for lam in lambdas:
                var = risk.lower_tail_var(tr.returns, alpha, tr.probs)
                k = int(np.searchsorted(atoms, var - 1e-12))
                mids = [
                    (atoms[j] + atoms[j + 1]) / 2
                    for j in (k - 1, k)
                    if 0 <= j < atoms.size - 1 and atoms[j + 1] - atoms[j] > 200 * h
                ]
                # exactly at a kink: the largest raw return tied with the atom, so every tied
                # trajectory has D <= eta despite rounding
                tied = tr.returns[np.abs(tr.returns - atoms[k]) <= 1e-11]
                points = [(m, False) for m in mids] + [(float(tied.max()), True)]
                for eta, at_kink in points:
                    args = (mdp, horizon, alpha, beta)
                    g_eta, g_theta, g_lam = lagrangian_gradients_paper(theta, eta, lam, *args)
                    f = lagrangian
                    fd_eta = (f(theta, eta + h, lam, *args) - f(theta, eta - h, lam, *args)) / (
                        2 * h
                    )
                    right = (f(theta, eta + h, lam, *args) - f(theta, eta, lam, *args)) / h
                    left = (f(theta, eta, lam, *args) - f(theta, eta - h, lam, *args)) / h
                    fd_lam = (f(theta, eta, lam + h, *args) - f(theta, eta, lam - h, *args)) / (
                        2 * h
                    )
                    fd_theta = np.zeros_like(theta)
                    for idx in np.ndindex(theta.shape):
                        e = np.zeros_like(theta)
                        e[idx] = h
                        fd_theta[idx] = (
                            f(theta + e, eta, lam, *args) - f(theta - e, eta, lam, *args)
                        ) / (2 * h)
                    kink_dist = float(np.min(np.abs(atoms - eta)))
                    rows.append(
                        {
                            "instance": i,
                            "gamma": gamma,
                            "alpha": alpha,
                            "lambda": lam,
                            "beta": beta,
                            "eta": eta,
                            "at_kink": at_kink,
                            "kink_distance": kink_dist,
                            "n_trajectories": int(tr.probs.size),
                            "grad_eta": g_eta,
                            "fd_eta": fd_eta,
                            "fd_eta_right": right,
                            "fd_eta_left": left,
                            "grad_lambda": g_lam,
                            "fd_lambda": fd_lam,
                            "error_eta": abs(g_eta - fd_eta),
                            "error_eta_right": abs(g_eta - right),
                            "error_lambda": abs(g_lam - fd_lam),
                            "error_theta": float(np.abs(g_theta - fd_theta).max()),
                            "norm_grad_theta": float(np.abs(g_theta).max()),
                        }
                    )
    df = pd.DataFrame(rows)
    smooth = df[~df["at_kink"]]
    kink = df[df["at_kink"]]
    summary = {
        "check": "lagrangian_gradients_appendix_b5",
        "n_instances": int(n_instances),
        "n_rows": len(df),
        "fd_step": h,
        "max_identity_error": float(
            smooth[["error_eta", "error_lambda", "error_theta"]].max().max()
        ),
        "max_error_eta_off_kink": float(smooth["error_eta"].max()),
        "max_error_lambda": float(df["error_lambda"].max()),
        "max_error_theta": float(df["error_theta"].max()),
        "min_kink_distance_off_kink": float(smooth["kink_distance"].min()),
        "max_error_eta_at_kink_vs_right_derivative": float(kink["error_eta_right"].max()),
        "max_error_eta_at_kink_vs_central_difference": float(kink["error_eta"].max()),
        "n_violations": int(
            (smooth[["error_eta", "error_lambda", "error_theta"]].max(axis=1) > 1e-6).sum()
        ),
        "max_ratio": None,
        "smallest_constant": None,
        "paper_constant": None,
    }
    return df, as_python(summary)
