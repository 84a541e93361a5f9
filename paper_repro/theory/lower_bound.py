"""Theorem 4 (Sec. 4.1, App. B.3): J(pi_c) >= (J(pi_s) - alpha M) / (1 - alpha).

The constrained optimum pi_c(alpha, beta) found by enumerating the deterministic policies of
small MDPs; how much of the bound's slack is used, when it is vacuous, and the two elementary
facts that make it impossible to violate.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from paper_repro import risk
from paper_repro import tabular as tab
from paper_repro.theory.common import (
    BOUND_TOL,
    as_python,
    bound_ratio,
    finite_horizon_instance,
    finite_max,
)

THEOREM4_ELEMENTARY_FACTS = (
    "pi_s feasible: J_c = J_s and the bound reads J_s <= M; pi_s infeasible: J_c >= "
    "-CVaR_alpha(-D(pi_c)) >= beta (mean >= lower-tail mean) and (J_s - alpha M)/(1 - alpha) <= "
    "mean of the worst 1 - alpha of D(pi_s) < beta; so with the worst-(1 - alpha) reading the "
    "theorem holds on every instance and a numerical check of it cannot fail"
)


def check_theorem4(
    n_instances: int = 40,
    seed: int = 0,
    n_states: tuple[int, int] = (2, 4),
    n_actions: tuple[int, int] = (2, 3),
    horizons: tuple[int, ...] = (2, 3, 4),
    gammas: tuple[float, ...] = (0.5, 0.9, 0.99),
    alphas: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 0.9),
    beta_quantiles: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0),
    tail_convention: str = "lower_mass_1_minus_alpha",
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Theorem 4 with pi_s and pi_c found by enumerating stationary deterministic policies.

    Both optima are taken over the same class (A^S stationary deterministic policies, exact
    finite-horizon return distributions). The true constrained optimum may be stochastic or
    history dependent, so this checks the statement on that class, not the paper's pi_c itself.
    ``beta`` is set to quantiles of ``-CVaR_alpha(-D)`` over the class (``beta_kind =
    "quantile"``) and to points between ``-CVaR_alpha(-D(pi_s))`` and the class maximum
    (``"above_pi_s"``: pi_s infeasible, the proof's second case), so the feasible set is never
    empty. ``M`` is the largest return of any feasible trajectory (the tightest valid
    bound); ``rhs_M_rmax`` uses the looser ``max|R| (1 - gamma^H)/(1 - gamma)``.

    ``tail_convention``: ``"lower_mass_1_minus_alpha"`` (default; ``-CVaR_alpha(-D)`` is the mean
    of the worst ``1 - alpha`` fraction, as in :mod:`paper_repro.risk` and the proof's second
    half) or ``"lower_mass_alpha"`` (the worst ``alpha`` fraction, as the proof's first half
    writes it), to show which reading the statement needs.

    Normalised form: the theorem is ``J_s - J_c <= c * alpha (M - J_s) / (1 - alpha)`` with
    ``c = 1``; ``smallest_constant`` is the largest observed
    ``(J_s - J_c)(1 - alpha) / (alpha (M - J_s))``.

    Why no row can violate it under the default reading (:data:`THEOREM4_ELEMENTARY_FACTS`):
    if pi_s is feasible then ``J_c = J_s`` and the bound reduces to ``J_s <= M``; if not, every
    feasible policy has ``J >= -CVaR_alpha(-D) >= beta`` (a mean is at least its lower-tail mean)
    and ``(J_s - alpha M)/(1 - alpha) <= -CVaR_alpha(-D(pi_s)) < beta`` (the best ``alpha`` of the
    mass averages at most ``M``). Each row records which of the two covers it
    (``reduces_to_J_s_le_M``, ``implied_by_beta``); a violation is possible only in rows covered
    by neither (``n_rows_not_covered_by_elementary_facts``), which needs the worst-alpha reading.
    """
    if tail_convention not in ("lower_mass_1_minus_alpha", "lower_mass_alpha"):
        raise ValueError(f"unknown tail_convention {tail_convention!r}")
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(int(n_instances)):
        mdp, S, A, H, gamma, atoms = finite_horizon_instance(
            rng, i, n_states, n_actions, horizons, gammas, atom_concentration=1.0
        )
        dists = [
            tab.return_distribution(mdp, pi, H) for pi in tab.enumerate_deterministic_policies(S, A)
        ]
        J = np.array([v @ p for v, p in dists])
        d_min, M = tab.return_range(mdp, H)
        M_rmax = mdp.max_abs_reward * (1 - gamma**H) / (1 - gamma)
        j_s = float(J.max())
        for alpha in alphas:
            level = alpha if tail_convention == "lower_mass_1_minus_alpha" else 1 - alpha
            ltm = np.array([risk.lower_tail_mean(v, level, p) for v, p in dists])
            ltm_s = float(ltm[int(np.argmax(J))])
            # mean of the worst (1 - alpha) of pi_s's returns, whatever the convention: the
            # remaining alpha of the mass averages at most M, so J_s <= alpha M + (1 - alpha) this
            vals_s, probs_s = dists[int(np.argmax(J))]
            worst_share_s = risk.lower_tail_mean(vals_s, alpha, probs_s)
            betas = [
                ("quantile", q, float(np.quantile(ltm, q, method="lower"))) for q in beta_quantiles
            ]
            if ltm.max() > ltm_s + 1e-9:
                # betas above -CVaR(-D(pi_s)): pi_s infeasible (the theorem's second case)
                betas += [
                    ("above_pi_s", f, ltm_s + f * (float(ltm.max()) - ltm_s))
                    for f in (0.25, 0.5, 1.0)
                ]
            for beta_kind, q, beta in betas:
                feasible = ltm >= beta - 1e-12
                j_c = float(J[feasible].max())
                rhs = (j_s - alpha * M) / (1 - alpha)
                rhs_rmax = (j_s - alpha * M_rmax) / (1 - alpha)
                denom = alpha * (M - j_s) / (1 - alpha)
                rows.append(
                    {
                        "instance": i,
                        "n_states": S,
                        "n_actions": A,
                        "n_policies": len(dists),
                        "horizon": H,
                        "gamma": gamma,
                        "discrete_rewards": atoms,
                        "alpha": alpha,
                        "beta_kind": beta_kind,
                        "beta_level": q,
                        "beta": beta,
                        "n_feasible": int(feasible.sum()),
                        "pi_s_feasible": bool(ltm_s >= beta - 1e-12),
                        "lower_tail_pi_s": ltm_s,
                        "worst_1_minus_alpha_mean_pi_s": worst_share_s,
                        "J_s": j_s,
                        "J_c": j_c,
                        "min_J_feasible": float(J[feasible].min()),
                        "M": M,
                        "M_rmax": M_rmax,
                        "min_return": d_min,
                        "rhs": rhs,
                        "rhs_M_rmax": rhs_rmax,
                        "slack": j_c - rhs,
                        "constant_needed": bound_ratio(j_s - j_c, denom),
                        "non_vacuous": bool(rhs > d_min),
                        "rhs_below_beta": bool(rhs < beta),
                    }
                )
    df = pd.DataFrame(rows)
    df["violates"] = df["J_c"] < df["rhs"] - BOUND_TOL
    df["violates_M_rmax"] = df["J_c"] < df["rhs_M_rmax"] - BOUND_TOL
    df["some_feasible_below_rhs"] = df["min_J_feasible"] < df["rhs"] - BOUND_TOL
    feasible_s = df["pi_s_feasible"]
    df["reduces_to_J_s_le_M"] = (
        feasible_s & (df["J_c"] == df["J_s"]) & (df["J_s"] <= df["M"] + BOUND_TOL)
    )
    df["implied_by_beta"] = (
        ~feasible_s & (df["J_c"] >= df["beta"] - BOUND_TOL) & (df["rhs"] <= df["beta"] + BOUND_TOL)
    )
    df["covered_by_elementary_facts"] = df["reduces_to_J_s_le_M"] | df["implied_by_beta"]
    df["split_fact_holds"] = (
        df["J_s"]
        <= df["alpha"] * df["M"]
        + (1 - df["alpha"]) * df["worst_1_minus_alpha_mean_pi_s"]
        + BOUND_TOL
    )
    spread = (df["M"] - df["min_return"]).replace(0, np.nan)
    ce_mdp, ce_h, ce_alpha, ce_beta = theorem4_convention_counterexample()
    summary = {
        "check": "theorem4_constrained_lower_bound",
        "n_instances": int(n_instances),
        "n_rows": len(df),
        "max_identity_error": None,
        "n_violations": int(df["violates"].sum()),
        "n_violations_M_rmax": int(df["violates_M_rmax"].sum()),
        "n_rows_some_feasible_policy_below_rhs_pi_s_feasible": int(
            df.loc[df["pi_s_feasible"], "some_feasible_below_rhs"].sum()
        ),
        "n_rows_some_feasible_policy_below_rhs_pi_s_infeasible": int(
            df.loc[~df["pi_s_feasible"], "some_feasible_below_rhs"].sum()
        ),
        "max_ratio": finite_max(df["constant_needed"]),
        "smallest_constant": finite_max(df["constant_needed"]),
        "paper_constant": 1.0,
        "bound_form": "J_s - J_c <= c * alpha (M - J_s) / (1 - alpha)",
        "tail_convention": tail_convention,
        "n_rhs_above_beta": int((~df["rhs_below_beta"]).sum()),
        "n_non_vacuous": int(df["non_vacuous"].sum()),
        "frac_non_vacuous": float(df["non_vacuous"].mean()),
        "n_non_vacuous_M_rmax": int((df["rhs_M_rmax"] > df["min_return"]).sum()),
        "frac_rhs_below_beta_when_pi_s_infeasible": (
            float(df.loc[~df["pi_s_feasible"], "rhs_below_beta"].mean())
            if (~df["pi_s_feasible"]).any()
            else None
        ),
        "n_rows_pi_s_infeasible": int((~df["pi_s_feasible"]).sum()),
        "elementary_facts": THEOREM4_ELEMENTARY_FACTS,
        "n_rows_reduces_to_J_s_le_M": int(df["reduces_to_J_s_le_M"].sum()),
        "n_rows_implied_by_beta": int(df["implied_by_beta"].sum()),
        "n_rows_not_covered_by_elementary_facts": int((~df["covered_by_elementary_facts"]).sum()),
        "n_violations_in_covered_rows": int(
            (df["violates"] & df["covered_by_elementary_facts"]).sum()
        ),
        "n_rows_split_fact_fails": int((~df["split_fact_holds"]).sum()),
        "min_normalised_slack": float((df["slack"] / spread).min()),
        "median_normalised_slack": float((df["slack"] / spread).median()),
        "policy_class": "stationary deterministic (A^S policies), both pi_s and pi_c",
        "convention_counterexample": {
            conv: constrained_optimum(ce_mdp, ce_h, ce_alpha, ce_beta, conv)
            for conv in ("lower_mass_1_minus_alpha", "lower_mass_alpha")
        },
    }
    return df, as_python(summary)


def constrained_optimum(
    mdp: tab.TabularMDP,
    horizon: int,
    alpha: float,
    beta: float,
    tail_convention: str = "lower_mass_1_minus_alpha",
) -> dict[str, Any]:
    """pi_s, pi_c (over stationary deterministic policies) and Theorem 4's right side for one
    (MDP, alpha, beta); ``M`` is the largest feasible trajectory return.

    See :func:`check_theorem4` for ``tail_convention``."""
    level = alpha if tail_convention == "lower_mass_1_minus_alpha" else 1 - alpha
    dists = [
        tab.return_distribution(mdp, pi, horizon)
        for pi in tab.enumerate_deterministic_policies(mdp.n_states, mdp.n_actions)
    ]
    J = np.array([v @ p for v, p in dists])
    ltm = np.array([risk.lower_tail_mean(v, level, p) for v, p in dists])
    feasible = ltm >= beta - 1e-12
    _, M = tab.return_range(mdp, horizon)
    j_s = float(J.max())
    rhs = (j_s - alpha * M) / (1 - alpha)
    j_c = float(J[feasible].max()) if feasible.any() else math.nan
    return {
        "alpha": float(alpha),
        "beta": float(beta),
        "tail_convention": tail_convention,
        "J_s": j_s,
        "lower_tail_pi_s": float(ltm[int(np.argmax(J))]),
        "J_c": j_c,
        "M": M,
        "rhs": rhs,
        "holds": bool(j_c >= rhs - BOUND_TOL),
    }


def theorem4_convention_counterexample() -> tuple[tab.TabularMDP, int, float, float]:
    """Theorem 4 fails if ``-CVaR_alpha(-D)`` is read as the mean of the worst *alpha* fraction.

    From state 0 a "risky" action reaches state 1 (+1 next step) w.p. 0.9 or state 2 (-1) w.p.
    0.1; a "safe" action reaches state 3 (-0.9). With gamma = 0.5, H = 2, alpha = 0.1 and
    beta = -0.45, the worst-10% mean makes the risky policy (J = 0.4) infeasible and leaves
    J_c = -0.45 < (J_s - alpha M)/(1 - alpha) = 0.389. Under the worst-(1-alpha) reading (the
    one the proof's second half uses and :mod:`paper_repro.risk` implements) the risky policy is
    feasible and the theorem holds. Returns (mdp, horizon, alpha, beta).
    """
    P = np.zeros((4, 2, 4))
    P[0, 0, 1], P[0, 0, 2] = 0.9, 0.1  # risky
    P[0, 1, 3] = 1.0  # safe
    P[1:, :, 0] = 1.0
    R = np.array([[0.0, 0.0], [1.0, 1.0], [-1.0, -1.0], [-0.9, -0.9]])
    mdp = tab.TabularMDP(P, R, 0.5, np.array([1.0, 0.0, 0.0, 0.0]))
    return mdp, 2, 0.1, -0.45
