"""Theorem 1 (Sec. 3.2, App. B.1): the return under a transition disturbance P -> P-hat.

The identity J(M-hat) - J(M) = gamma/(1-gamma) E_{d^pi_{M-hat}} E_pi E_{P-hat} (1 - P/P-hat) V
(checked in its sum-of-differences form) and the bound
|J(M) - J(M-hat)| <= 2 gamma/(1-gamma) max_{s,a} D_TV(P, P-hat) VFR, on random tabular MDPs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from paper_repro import tabular as tab
from paper_repro.theory.common import BOUND_TOL, as_python, bound_ratio, finite_max


def transition_identity(mdp: tab.TabularMDP, pi: np.ndarray, P_hat: np.ndarray) -> dict[str, Any]:
    """All quantities of Theorem 1 for one (MDP, policy, perturbed kernel).

    The identity is evaluated in the sum-of-differences form that the proof derives,

        J_hat - J = gamma/(1-gamma) sum_s d_hat(s) sum_a pi(a|s) sum_s' (P_hat - P)(s'|s,a) V(s'),

    with ``d_hat`` the discounted state distribution under ``P_hat`` and ``V`` the value under the
    nominal ``P``. The paper's importance-ratio form ``E_{s'~P_hat}(1 - P/P_hat) V`` equals this
    only where ``P_hat > 0`` wherever ``P > 0``; it is also returned (summing over ``P_hat > 0``
    only), so the failure where ``P_hat = 0 < P`` can be seen.
    """
    g = mdp.gamma
    V, _ = tab.evaluate_policy(mdp, pi)
    J = float(mdp.mu @ V)
    mdp_hat = mdp.with_transitions(P_hat)
    J_hat = tab.expected_return(mdp_hat, pi)
    d_hat = tab.discounted_state_distribution(mdp_hat, pi)
    P, Ph = mdp.P, mdp_hat.P
    weight = d_hat[:, None] * pi  # (S, A): d_hat(s) pi(a|s)
    inner_diff = (Ph - P) @ V  # (S, A)
    rhs = g / (1 - g) * float((weight * inner_diff).sum())
    on_support = Ph > 0
    inner_ratio = np.where(on_support, Ph - P, 0.0) @ V  # E_{s'~P_hat}(1 - P/P_hat) V
    rhs_ratio = g / (1 - g) * float((weight * inner_ratio).sum())
    ratio_defined = bool(np.all(on_support | (P == 0)))
    tv = tab.tv_distance(P, Ph, axis=-1)  # (S, A)
    vfr = tab.value_function_range(V)
    max_tv = float(tv.max())
    exp_tv = float((weight * tv).sum())
    diff = abs(J - J_hat)
    k = g / (1 - g)
    return {
        "J": J,
        "J_hat": J_hat,
        "delta_J": J_hat - J,
        "abs_delta_J": diff,
        "identity_rhs": rhs,
        "identity_error": abs((J_hat - J) - rhs),
        "ratio_form_rhs": rhs_ratio,
        "ratio_form_error": abs((J_hat - J) - rhs_ratio),
        "ratio_form_defined": ratio_defined,
        "max_tv": max_tv,
        "expected_tv": exp_tv,
        "vfr": vfr,
        "bound_paper": 2 * k * max_tv * vfr,
        "bound_proof": k * max_tv * vfr,
        "bound_proof_expected_tv": k * exp_tv * vfr,
        "ratio_paper": bound_ratio(diff, 2 * k * max_tv * vfr),
        "constant_needed": bound_ratio(diff, k * max_tv * vfr),
        "ratio_expected_tv": bound_ratio(diff, k * exp_tv * vfr),
    }


def tight_transition_instance(
    gamma: float, eps: float
) -> tuple[tab.TabularMDP, np.ndarray, np.ndarray]:
    """A 2-state MDP on which ``|J - J_hat| = gamma/(1-gamma) * maxTV * VFR`` exactly.

    Both actions lead to state 0; ``R = +1`` in state 0 and ``-1`` in state 1, so ``VFR = 2``.
    The perturbation moves ``eps`` mass of every row from state 0 (max V) to state 1 (min V),
    so every term of the identity equals ``-eps * VFR``. Returns (mdp, pi, P_hat).
    """
    P = np.zeros((2, 2, 2))
    P[:, :, 0] = 1.0
    R = np.array([[1.0, 1.0], [-1.0, -1.0]])
    mdp = tab.TabularMDP(P, R, gamma, np.array([1.0, 0.0]))
    P_hat = np.zeros_like(P)
    P_hat[:, :, 0] = 1.0 - eps
    P_hat[:, :, 1] = eps
    pi = np.full((2, 2), 0.5)
    return mdp, pi, P_hat


def check_theorem1(
    n_instances: int = 200,
    seed: int = 0,
    n_states: tuple[int, int] = (2, 8),
    n_actions: tuple[int, int] = (2, 4),
    gammas: tuple[float, ...] = (0.5, 0.9, 0.99),
    eps_grid: tuple[float, ...] = (0.01, 0.03, 0.1, 0.3, 1.0),
    kinds: tuple[str, ...] = ("mix", "mix_sparse", "shift_to_worst"),
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Theorem 1 on random MDPs, policies and perturbations.

    Per instance: a random MDP (half of them with sparse rows, support 2) and a random policy;
    per ``eps`` and perturbation kind one row:

    * ``mix``: mix each row with a random full kernel to TV ``eps``;
    * ``mix_sparse``: mix with a random deterministic kernel (``eps = 1`` replaces rows);
    * ``shift_to_worst``: move ``eps`` mass of every row to ``argmin V`` (adversarial; empties
      states, so ``P_hat = 0 < P`` happens).

    Normalised bound: ``|J - J_hat| <= c * gamma/(1-gamma) * maxTV * VFR``; the paper's theorem
    states ``c = 2``, the proof's last line gives ``c = 1``. ``smallest_constant`` is the
    largest ``constant_needed`` over the rows (random instances), and
    ``smallest_constant_incl_tight_instance`` also includes :func:`tight_transition_instance`.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(int(n_instances)):
        S = int(rng.integers(n_states[0], n_states[1] + 1))
        A = int(rng.integers(n_actions[0], n_actions[1] + 1))
        gamma = float(rng.choice(gammas))
        support = 2 if (i % 2 == 1 and S > 2) else None
        mdp = tab.random_mdp(S, A, gamma, rng, support=support)
        pi = tab.random_policy(S, A, rng, concentration=float(rng.choice([0.3, 1.0, 3.0])))
        V, _ = tab.evaluate_policy(mdp, pi)
        for eps in eps_grid:
            for kind in kinds:
                if kind == "mix":
                    P_hat = tab.perturb_transitions(mdp.P, eps, rng)
                elif kind == "mix_sparse":
                    P_hat = tab.perturb_transitions(mdp.P, eps, rng, support=1)
                elif kind == "shift_to_worst":
                    P_hat = tab.shift_mass_to_worst(mdp.P, V, eps)
                else:
                    raise ValueError(f"unknown perturbation kind {kind!r}")
                out = transition_identity(mdp, pi, P_hat)
                rows.append(
                    {
                        "instance": i,
                        "n_states": S,
                        "n_actions": A,
                        "gamma": gamma,
                        "sparse_P": support is not None,
                        "eps_target": eps,
                        "kind": kind,
                        **out,
                    }
                )
    df = pd.DataFrame(rows)
    df["violates_paper"] = df["abs_delta_J"] > df["bound_paper"] + BOUND_TOL
    df["violates_proof_constant"] = df["abs_delta_J"] > df["bound_proof"] + BOUND_TOL
    df["violates_expected_tv"] = df["abs_delta_J"] > df["bound_proof_expected_tv"] + BOUND_TOL

    tight = []
    for gamma in gammas:
        for eps in (0.05, 0.3, 1.0):
            m, p, Ph = tight_transition_instance(gamma, eps)
            tight.append(transition_identity(m, p, Ph)["constant_needed"])
    undefined = df[~df["ratio_form_defined"]]
    summary = {
        "check": "theorem1_transition_bound",
        "n_instances": int(n_instances),
        "n_rows": len(df),
        "max_identity_error": float(df["identity_error"].max()),
        "n_violations": int(df["violates_paper"].sum()),
        "n_violations_constant_1": int(df["violates_proof_constant"].sum()),
        "n_violations_expected_tv_bound": int(df["violates_expected_tv"].sum()),
        "max_ratio": finite_max(df["ratio_paper"]),
        "smallest_constant": finite_max(df["constant_needed"]),
        "smallest_constant_incl_tight_instance": max(finite_max(df["constant_needed"]), *tight),
        "tight_instance_constant": [float(t) for t in tight],
        "paper_constant": 2.0,
        "proof_constant": 1.0,
        "bound_form": "|J - J_hat| <= c * gamma/(1-gamma) * max_{s,a} TV * VFR",
        "n_rows_ratio_form_undefined": len(undefined),
        "max_ratio_form_error_where_undefined": (
            float(undefined["ratio_form_error"].max()) if len(undefined) else None
        ),
        "max_ratio_form_error_where_defined": float(
            df.loc[df["ratio_form_defined"], "ratio_form_error"].max()
        ),
    }
    return df, as_python(summary)
