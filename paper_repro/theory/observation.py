"""Theorem 2 (Sec. 3.3, App. B.1): the return under an observation adversary nu.

The identity for J(pi_nu) - J(pi), the bound (gamma/(1-gamma)) eps VFR + (2/(1-gamma)) eps
max|R|, its tightness on hand-made instances, and its comparison with Zhang et al.'s bound
(:mod:`paper_repro.theory.zhang`), on random tabular MDPs with random and greedy adversaries.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from paper_repro import tabular as tab
from paper_repro.theory.common import BOUND_TOL, as_python, bound_ratio, finite_max
from paper_repro.theory.zhang import (
    COMPARISON_RTOL,
    ZHANG_CONDITION,
    ZHANG_SOURCE,
    compare_bounds,
    theorem2_bound,
    vfr_as_fraction,
    zhang_bound_original,
    zhang_bound_restated,
    zhang_comparison_instances,
    zhang_condition_class,
)


def observation_identity(mdp: tab.TabularMDP, pi: np.ndarray, nu: np.ndarray) -> dict[str, Any]:
    """All quantities of Theorem 2 for one (MDP, policy, adversary ``nu``).

    Identity (sum-of-differences form, ``dpi(a|s) = pi(a|nu(s)) - pi(a|s)``):

        J(pi_nu) - J(pi) = gamma/(1-gamma) sum_s d_nu(s) sum_a dpi(a|s) sum_s' P(s'|s,a) V(s')
                         +     1/(1-gamma) sum_s d_nu(s) sum_a dpi(a|s) R(s, a)
                         =: T1 + T2,

    with ``d_nu`` the discounted state distribution of ``pi_nu`` and ``V`` the value of ``pi``.
    The bound is compared with Zhang et al.'s as they state it (``*_zhang_original``) and as the
    paper restates it (``*_zhang_restated``), at the same ``eps``.
    """
    g = mdp.gamma
    S = mdp.n_states
    pi = tab.check_policy(pi, S, mdp.n_actions)
    nu = tab.check_adversary(nu, S)
    pi_nu = tab.perturbed_policy(pi, nu)
    V, Q = tab.evaluate_policy(mdp, pi)
    J = float(mdp.mu @ V)
    J_nu = tab.expected_return(mdp, pi_nu)
    d_nu = tab.discounted_state_distribution(mdp, pi_nu)
    dpi = pi_nu - pi
    PV = mdp.P @ V  # (S, A)
    T1 = g / (1 - g) * float(d_nu @ (dpi * PV).sum(axis=1))
    T2 = 1 / (1 - g) * float(d_nu @ (dpi * mdp.R).sum(axis=1))
    # paper's ratio form E_{a~pi(.|nu(s))}(1 - pi(a|s)/pi(a|nu(s))) X, summed where pi_nu > 0
    dpi_ratio = np.where(pi_nu > 0, dpi, 0.0)
    rhs_ratio = float(d_nu @ (dpi_ratio * (g * PV + mdp.R)).sum(axis=1)) / (1 - g)
    ratio_defined = bool(np.all((pi_nu > 0) | (pi == 0)))
    tv_s = tab.tv_distance(pi, pi_nu, axis=1)
    eps = float(tv_s.max())
    vfr = tab.value_function_range(V)
    rmax = mdp.max_abs_reward
    diff = abs(J_nu - J)
    k = g / (1 - g)
    bound = theorem2_bound(eps, g, vfr, rmax)
    zhang = zhang_bound_original(eps, g, rmax)
    restated = zhang_bound_restated(eps, g, rmax)
    q_span = float((Q.max(axis=1) - Q.min(axis=1)).max())
    bound_qspan = eps * q_span / (1 - g)
    return {
        "J": J,
        "J_nu": J_nu,
        "delta_J": J_nu - J,
        "abs_delta_J": diff,
        "T1": T1,
        "T2": T2,
        "identity_error": abs((J_nu - J) - (T1 + T2)),
        "ratio_form_error": abs((J_nu - J) - rhs_ratio),
        "ratio_form_defined": ratio_defined,
        "eps_pi": eps,
        "expected_tv": float(d_nu @ tv_s),
        "vfr": vfr,
        "vfr_fraction": vfr_as_fraction(vfr, g, rmax),
        "max_abs_V": float(np.abs(V).max()),
        "max_abs_R": rmax,
        "bound_paper": bound,
        "bound_zhang_original": zhang,
        "bound_zhang_restated": restated,
        "bound_qspan": bound_qspan,
        "ratio_paper": bound_ratio(diff, bound),
        "ratio_zhang_original": bound_ratio(diff, zhang),
        "ratio_zhang_restated": bound_ratio(diff, restated),
        "ratio_qspan": bound_ratio(diff, bound_qspan),
        "ratio_T1": bound_ratio(abs(T1), k * eps * vfr),
        "ratio_T2": bound_ratio(abs(T2), 2 / (1 - g) * eps * rmax),
        "paper_over_zhang_original": bound / zhang if zhang > 0 else math.nan,
        "paper_over_zhang_restated": bound / restated if restated > 0 else math.nan,
        "paper_vs_zhang_original": compare_bounds(bound, zhang),
        "paper_vs_zhang_restated": compare_bounds(bound, restated),
        "condition_vs_zhang_original": zhang_condition_class(eps, g, vfr, rmax),
        # the two links of the paper's chain VFR <= 2 max|V| <= 2 max|R|/(1-gamma): true for
        # every MDP, so these are checks of the implementation, not evidence for the claim
        "vfr_le_2maxV": bool(vfr <= 2 * np.abs(V).max() + 1e-12),
        "maxV_le_maxR_over_1mg": bool(np.abs(V).max() <= rmax / (1 - g) + 1e-12),
    }


def tight_observation_instances(gamma: float) -> dict[str, tuple]:
    """Hand-made instances on which each part of Theorem 2's bound is attained.

    * ``"vfr_term"``: state-only rewards (so ``T2 = 0``) with ``|J_nu - J| = |T1| =
      gamma/(1-gamma) eps VFR`` (eps = 1, VFR = 2): the VFR coefficient cannot be smaller.
    * ``"reward_term"``: ``VFR = 0`` and ``|J_nu - J| = 2/(1-gamma) eps max|R|``: the whole
      bound is attained, so no constant below 1 multiplies it validly.

    Returns ``{name: (mdp, pi, nu)}``.
    """
    # VFR-term instance: states 0 (best), 1 (worst), 2 (decoy); action 0 -> state 0, action 1 -> 1.
    P = np.zeros((3, 2, 3))
    P[:, 0, 0] = 1.0
    P[:, 1, 1] = 1.0
    R = np.repeat(np.array([[1.0], [-1.0], [1.0]]), 2, axis=1)
    pi = tab.deterministic_policy(np.array([0, 0, 1]), 2)
    vfr_case = (tab.TabularMDP(P, R, gamma, np.array([1.0, 0.0, 0.0])), pi, np.array([2, 2, 2]))
    # Reward-term instance: states H (0), L (1); every transition goes to H.
    P2 = np.zeros((2, 2, 2))
    P2[:, :, 0] = 1.0
    R2 = np.array([[1.0, -1.0], [-1.0, 1.0]])
    pi2 = tab.deterministic_policy(np.array([0, 1]), 2)
    rew_case = (tab.TabularMDP(P2, R2, gamma, np.array([1.0, 0.0])), pi2, np.array([1, 1]))
    return {"vfr_term": vfr_case, "reward_term": rew_case}


def check_theorem2(
    n_instances: int = 200,
    seed: int = 0,
    n_states: tuple[int, int] = (2, 8),
    n_actions: tuple[int, int] = (2, 4),
    gammas: tuple[float, ...] = (0.1, 0.3, 0.5, 0.9, 0.99),
    adversaries: tuple[str, ...] = ("random", "greedy"),
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Theorem 2 on random MDPs, policies (Dirichlet or deterministic) and adversaries.

    Bound (paper): ``|J - J_nu| <= gamma/(1-gamma) eps VFR + 2/(1-gamma) eps max|R|``. It is
    compared, at the same eps, with Zhang et al. (2020) Theorem 5 as they state it,
    ``2 [1 + gamma/(1-gamma)^2] eps max|R|`` (``vs_zhang_original``; see :data:`ZHANG_SOURCE`),
    and as the paper restates it, ``(2 gamma/(1-gamma)^2 + 2/(1-gamma)) eps max|R|``
    (``vs_zhang_restated``, which the paper's bound can never exceed). The analytic condition
    :data:`ZHANG_CONDITION` is checked against the measured order on every row and on
    :func:`zhang_comparison_instances` (``condition_agreement``). ``smallest_constant`` is the
    largest ``|J - J_nu| / bound`` (random instances); ``smallest_constant_incl_tight_instances``
    adds :func:`tight_observation_instances`.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(int(n_instances)):
        S = int(rng.integers(n_states[0], n_states[1] + 1))
        A = int(rng.integers(n_actions[0], n_actions[1] + 1))
        gamma = float(rng.choice(gammas))
        mdp = tab.random_mdp(S, A, gamma, rng, support=2 if i % 3 == 2 and S > 2 else None)
        policy_kind = ["dirichlet_0.3", "dirichlet_1", "deterministic"][i % 3]
        if policy_kind == "deterministic":
            pi = tab.deterministic_policy(rng.integers(0, A, size=S), A)
        else:
            pi = tab.random_policy(S, A, rng, concentration=float(policy_kind.split("_")[1]))
        _, Q = tab.evaluate_policy(mdp, pi)
        for adv in adversaries:
            if adv == "random":
                nu = tab.random_observation_adversary(S, rng)
            elif adv == "greedy":
                nu = tab.greedy_observation_adversary(pi, Q)
            else:
                raise ValueError(f"unknown adversary {adv!r}")
            out = observation_identity(mdp, pi, nu)
            rows.append(
                {
                    "instance": i,
                    "n_states": S,
                    "n_actions": A,
                    "gamma": gamma,
                    "policy": policy_kind,
                    "adversary": adv,
                    **out,
                }
            )
    df = pd.DataFrame(rows)
    df["violates_paper"] = df["abs_delta_J"] > df["bound_paper"] + BOUND_TOL
    # Zhang et al. bound the drop J - J_nu (their theorem is one-sided); |J - J_nu| is stronger
    df["violates_zhang_original"] = -df["delta_J"] > df["bound_zhang_original"] + BOUND_TOL
    df["violates_zhang_original_abs"] = df["abs_delta_J"] > df["bound_zhang_original"] + BOUND_TOL
    df["violates_zhang_restated"] = df["abs_delta_J"] > df["bound_zhang_restated"] + BOUND_TOL
    k = df["gamma"] / (1 - df["gamma"])
    df["violates_T1_bound"] = df["T1"].abs() > k * df["eps_pi"] * df["vfr"] + BOUND_TOL
    df["violates_T2_bound"] = (
        df["T2"].abs() > 2 / (1 - df["gamma"]) * df["eps_pi"] * df["max_abs_R"] + BOUND_TOL
    )
    df["condition_agrees"] = df["condition_vs_zhang_original"] == df["paper_vs_zhang_original"]
    tight = {}
    for gamma in gammas:
        for name, (m, p, nu) in tight_observation_instances(gamma).items():
            out = observation_identity(m, p, nu)
            tight[f"{name}_gamma{gamma}"] = {
                "ratio_paper": out["ratio_paper"],
                "ratio_T1": out["ratio_T1"],
                "ratio_T2": out["ratio_T2"],
                "identity_error": out["identity_error"],
                "vfr_fraction": out["vfr_fraction"],
                "paper_vs_zhang_original": out["paper_vs_zhang_original"],
            }
    hand = zhang_comparison_table(gammas)
    nonzero = df[df["eps_pi"] > 0]
    both = pd.concat([df, hand], ignore_index=True)
    summary = {
        "check": "theorem2_observation_bound",
        "n_instances": int(n_instances),
        "n_rows": len(df),
        "n_rows_eps_positive": len(nonzero),
        "gammas": [float(g) for g in gammas],
        "max_identity_error": float(df["identity_error"].max()),
        "n_violations": int(df["violates_paper"].sum()),
        "n_violations_T1_bound": int(df["violates_T1_bound"].sum()),
        "n_violations_T2_bound": int(df["violates_T2_bound"].sum()),
        "max_ratio": finite_max(df["ratio_paper"]),
        "max_ratio_T1": finite_max(df["ratio_T1"]),
        "max_ratio_T2": finite_max(df["ratio_T2"]),
        "max_ratio_qspan_bound": finite_max(df["ratio_qspan"]),
        "smallest_constant": finite_max(df["ratio_paper"]),
        "smallest_constant_incl_tight_instances": max(
            [finite_max(df["ratio_paper"]) or 0.0] + [v["ratio_paper"] for v in tight.values()]
        ),
        "paper_constant": 1.0,
        "bound_form": "|J - J_nu| <= c * (gamma/(1-gamma) eps VFR + 2/(1-gamma) eps max|R|)",
        "tight_instances": tight,
        # --- comparison with Zhang et al., as they state it and as the paper restates it
        "zhang_original_source": ZHANG_SOURCE,
        "zhang_original_bound": "2 [1 + gamma/(1-gamma)^2] eps max|R|",
        "zhang_restated_bound": "(2 gamma/(1-gamma)^2 + 2/(1-gamma)) eps max|R|",
        "comparison_rtol": COMPARISON_RTOL,
        "comparison_rows": "rows with eps > 0 (eps = 0 rows have all bounds 0, i.e. equal)",
        "vs_zhang_original": _comparison_counts(nonzero, "zhang_original"),
        "vs_zhang_restated": _comparison_counts(nonzero, "zhang_restated"),
        "condition": ZHANG_CONDITION,
        "condition_agreement": {
            "n_rows": len(both),
            "n_random_rows": len(df),
            "n_hand_made_rows": len(hand),
            "n_condition_says_looser": int((both["condition_vs_zhang_original"] == "looser").sum()),
            "n_paper_looser": int((both["paper_vs_zhang_original"] == "looser").sum()),
            "n_condition_says_equal": int((both["condition_vs_zhang_original"] == "equal").sum()),
            "n_paper_equal": int((both["paper_vs_zhang_original"] == "equal").sum()),
            "n_agree": int(both["condition_agrees"].sum()),
            "n_disagree": int((~both["condition_agrees"]).sum()),
            "equality_tolerance": (
                f"|paper - zhang| <= {COMPARISON_RTOL:g} * zhang; for the condition the same "
                "tolerance carried through paper - zhang = eps gamma/(1-gamma) * margin"
            ),
        },
        "hand_made_comparison": hand[
            [
                "case",
                "gamma",
                "vfr_fraction",
                "eps_pi",
                "vfr",
                "abs_delta_J",
                "bound_paper",
                "bound_zhang_original",
                "bound_zhang_restated",
                "paper_over_zhang_original",
                "paper_vs_zhang_original",
                "condition_vs_zhang_original",
                "paper_vs_zhang_restated",
            ]
        ].to_dict(orient="records"),
        "max_paper_over_zhang_original_incl_hand_made": finite_max(
            both.loc[both["eps_pi"] > 0, "paper_over_zhang_original"]
        ),
        "n_violations_zhang_original": int(df["violates_zhang_original"].sum()),
        "n_violations_zhang_original_abs": int(df["violates_zhang_original_abs"].sum()),
        "n_violations_zhang_original_hand_made": int(
            (-hand["delta_J"] > hand["bound_zhang_original"] + BOUND_TOL).sum()
        ),
        # implied by n_violations = 0: the restatement is >= the paper's bound by algebra
        "n_violations_zhang_restated": int(df["violates_zhang_restated"].sum()),
        "n_rows_adversary_improves_return": int((df["delta_J"] > BOUND_TOL).sum()),
        "n_rows_ratio_form_undefined": int((~df["ratio_form_defined"]).sum()),
        "max_ratio_form_error_where_undefined": (
            float(df.loc[~df["ratio_form_defined"], "ratio_form_error"].max())
            if (~df["ratio_form_defined"]).any()
            else None
        ),
        # algebraic facts (hold for every MDP): sanity checks of the code, not evidence
        "all_vfr_le_2maxV": bool(df["vfr_le_2maxV"].all()),
        "all_maxV_le_maxR_over_1mg": bool(df["maxV_le_maxR_over_1mg"].all()),
    }
    return df, as_python(summary)


def _comparison_counts(rows: pd.DataFrame, reference: str) -> dict[str, Any]:
    """Tighter/equal/looser counts of the paper's bound against ``bound_<reference>`` and the
    largest ratio each way, overall and per gamma."""
    cls = rows[f"paper_vs_{reference}"]
    ref = rows[f"bound_{reference}"]
    paper = rows["bound_paper"]
    out: dict[str, Any] = {
        "n_rows": len(rows),
        "n_tighter": int((cls == "tighter").sum()),
        "n_equal": int((cls == "equal").sum()),
        "n_looser": int((cls == "looser").sum()),
        "max_paper_over_zhang": finite_max(paper / ref.where(ref > 0)),
        "max_zhang_over_paper": finite_max(ref / paper.where(paper > 0)),
        "median_paper_over_zhang": (
            float((paper / ref.where(ref > 0)).median()) if len(rows) else None
        ),
    }
    if "gamma" in rows:
        out["per_gamma"] = {
            str(g): {
                "n_rows": len(sub),
                "n_tighter": int((sub[f"paper_vs_{reference}"] == "tighter").sum()),
                "n_equal": int((sub[f"paper_vs_{reference}"] == "equal").sum()),
                "n_looser": int((sub[f"paper_vs_{reference}"] == "looser").sum()),
                "max_paper_over_zhang": finite_max(
                    sub["bound_paper"]
                    / sub[f"bound_{reference}"].where(sub[f"bound_{reference}"] > 0)
                ),
            }
            for g, sub in rows.groupby("gamma")
        }
    return out


def zhang_comparison_table(gammas: tuple[float, ...] = (0.1, 0.3, 0.5, 0.9, 0.99)) -> pd.DataFrame:
    """:func:`observation_identity` on :func:`zhang_comparison_instances` for each gamma, one row
    per (gamma, case), with the analytic class and the measured one side by side."""
    rows = []
    for gamma in gammas:
        for case, (v, (m, p, nu)) in zhang_comparison_instances(gamma).items():
            rows.append(
                {
                    "case": case,
                    "gamma": gamma,
                    "vfr_fraction_target": v,
                    **observation_identity(m, p, nu),
                }
            )
    df = pd.DataFrame(rows)
    df["condition_agrees"] = df["condition_vs_zhang_original"] == df["paper_vs_zhang_original"]
    return df
