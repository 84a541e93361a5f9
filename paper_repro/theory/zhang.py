"""Zhang et al.'s (2020, SA-MDP) bound, beside which the paper places Theorem 2.

Their bound as they state it, as the paper restates it (end of App. B.1), the paper's own
Theorem 2 bound, and the analytic condition under which the paper's is the looser one; the
hand-made instances on both sides of that condition. Evaluating them on instances is
:mod:`paper_repro.theory.observation`'s job.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from paper_repro import tabular as tab

# Equality tolerance when two bounds are compared: relative to Zhang et al.'s bound. Rows within it
# count as "equal"; the analytic condition uses the same tolerance, rescaled (see
# :func:`zhang_condition_class`), so the two classifications can differ only by rounding.
COMPARISON_RTOL = 1e-9


ZHANG_SOURCE = (
    "Zhang et al. (NeurIPS 2020, arXiv 2003.08938) Theorem 5: max_s {V_pi(s) - V~_{pi o nu*}(s)} "
    "<= alpha max_s max_{s^ in B(s)} D_TV(pi(.|s), pi(.|s^)), alpha = 2 [1 + gamma/(1-gamma)^2] "
    "max|R|; as transcribed for this project, not verified against the original (the theorem's text could "
    "not be reached); D_TV taken as half the L1 distance, as in the CPPO paper"
)


ZHANG_CONDITION = (
    "paper's Theorem 2 bound > Zhang et al.'s own bound  <=>  eps > 0 and gamma > 0 and "
    "VFR > 2 gamma max|R| / (1 - gamma)  (i.e. VFR / (2 max|R| / (1 - gamma)) > gamma); "
    "equal iff eps = 0 or gamma = 0 or VFR = 2 gamma max|R| / (1 - gamma)"
)


def theorem2_bound(eps: float, gamma: float, vfr: float, rmax: float) -> float:
    """The paper's Theorem 2 bound ``gamma/(1-gamma) eps VFR + 2/(1-gamma) eps max|R|``."""
    return gamma / (1 - gamma) * eps * vfr + 2 / (1 - gamma) * eps * rmax


def zhang_bound_original(eps: float, gamma: float, rmax: float) -> float:
    """Zhang et al.'s SA-MDP bound as they state it: ``2 [1 + gamma/(1-gamma)^2] max|R| eps``.

    Their Theorem 5 bounds ``max_s {V_pi(s) - V~(s)}`` under the optimal adversary in ``B(s)``;
    with ``B(s) = {nu(s)}`` the optimal adversary is ``nu`` itself and ``J(pi) - J(pi_nu)`` (an
    average over ``mu``) is at most that maximum, so the bound applies to the drop caused by any
    fixed ``nu`` with the same ``eps``. See :data:`ZHANG_SOURCE` for how the constant was sourced.
    """
    return 2 * (1 + gamma / (1 - gamma) ** 2) * rmax * eps


def zhang_bound_restated(eps: float, gamma: float, rmax: float) -> float:
    """Zhang et al.'s bound as the CPPO paper restates it at the end of Appendix B.1:
    ``(2 gamma/(1-gamma)^2 + 2/(1-gamma)) eps max|R|``. It is the paper's own bound with VFR
    replaced by its upper bound ``2 max|R|/(1-gamma)``, so it can never be the tighter one."""
    return (2 * gamma / (1 - gamma) ** 2 + 2 / (1 - gamma)) * eps * rmax


def paper_over_zhang_original(vfr_fraction: float | np.ndarray, gamma: float) -> Any:
    """Closed form of (paper's bound) / (Zhang et al.'s own bound) for ``eps > 0``, ``max|R| > 0``.

    With ``v = VFR / (2 max|R| / (1-gamma))`` in [0, 1] the ratio is
    ``(gamma v + 1 - gamma) / (1 - gamma + gamma^2)``: linear in ``v``, equal to 1 at ``v = gamma``,
    and largest (``1/(1 - gamma + gamma^2)``, at most 4/3 at ``gamma = 1/2``) at ``v = 1``.
    """
    v = np.asarray(vfr_fraction, dtype=np.float64)
    out = (gamma * v + 1 - gamma) / (1 - gamma + gamma**2)
    return float(out) if out.ndim == 0 else out


def compare_bounds(bound: float, reference: float, rtol: float = COMPARISON_RTOL) -> str:
    """``"tighter"``, ``"equal"`` or ``"looser"``: ``bound`` against ``reference``, with ties
    within ``rtol * |reference|``."""
    if abs(bound - reference) <= rtol * abs(reference):
        return "equal"
    return "tighter" if bound < reference else "looser"


def zhang_condition_class(
    eps: float, gamma: float, vfr: float, rmax: float, rtol: float = COMPARISON_RTOL
) -> str:
    """The paper's bound against Zhang et al.'s own, decided by the analytic condition only.

    ``paper - zhang = eps gamma/(1-gamma) (VFR - 2 gamma max|R|/(1-gamma))``, so the sign is that
    of the margin ``VFR - 2 gamma max|R|/(1-gamma)`` when ``eps, gamma > 0``, and the bounds
    coincide when ``eps = 0`` or ``gamma = 0``. The margin is called zero within
    ``rtol * zhang / (eps gamma/(1-gamma))``, the tolerance of :func:`compare_bounds` carried
    through that identity (it depends on gamma and max|R| only).
    """
    if eps <= 0 or gamma <= 0:
        return "equal"
    margin = vfr - 2 * gamma * rmax / (1 - gamma)
    scale = 2 * rmax * ((1 - gamma) / gamma + 1 / (1 - gamma))
    if abs(margin) <= rtol * scale:
        return "equal"
    return "looser" if margin > 0 else "tighter"


def vfr_as_fraction(vfr: float, gamma: float, rmax: float) -> float:
    """``VFR / (2 max|R| / (1-gamma))``, the VFR as a fraction of its largest possible value."""
    return vfr * (1 - gamma) / (2 * rmax) if rmax > 0 else math.nan


def zhang_comparison_instance(
    gamma: float, vfr_fraction: float, rmax: float = 1.0
) -> tuple[tab.TabularMDP, np.ndarray, np.ndarray]:
    """A 3-state instance with ``eps = 1`` and ``VFR = vfr_fraction * 2 rmax / (1-gamma)``.

    State 0 (start) pays ``rmax`` for both actions; action 0 leads to state 1 (absorbing, pays
    ``rmax``), action 1 to state 2 (absorbing, pays ``rmax (1 - 2 vfr_fraction)``). The policy
    takes action 0 in states 0 and 1 and action 1 in state 2; the adversary shows state 2 when
    the agent is in state 0, so the agent heads for the bad state. Then ``V(0) = V(1) =
    rmax/(1-gamma)``, ``V(2) = rmax (1 - 2 v)/(1-gamma)`` and ``|J - J_nu| = gamma VFR``.
    ``vfr_fraction = 1`` is the worst case of the paper's chain (VFR = 2 max|R|/(1-gamma));
    by :data:`ZHANG_CONDITION` the paper's bound is looser than Zhang et al.'s exactly when
    ``vfr_fraction > gamma``. Returns (mdp, pi, nu).
    """
    if not 0.0 <= vfr_fraction <= 1.0:
        raise ValueError(f"vfr_fraction must be in [0, 1]; got {vfr_fraction}")
    if not 0.0 <= rmax <= 1.0:
        raise ValueError(f"rmax must be in [0, 1]; got {rmax}")
    P = np.zeros((3, 2, 3))
    P[0, 0, 1] = 1.0
    P[0, 1, 2] = 1.0
    P[1, :, 1] = 1.0
    P[2, :, 2] = 1.0
    r_bad = rmax * (1 - 2 * vfr_fraction)
    R = np.array([[rmax, rmax], [rmax, rmax], [r_bad, r_bad]])
    pi = tab.deterministic_policy(np.array([0, 0, 1]), 2)
    mdp = tab.TabularMDP(P, R, gamma, np.array([1.0, 0.0, 0.0]))
    return mdp, pi, np.array([2, 1, 2])


def zhang_comparison_instances(gamma: float, rmax: float = 1.0) -> dict[str, tuple]:
    """:func:`zhang_comparison_instance` on both sides of the threshold ``vfr_fraction = gamma``.

    ``"fails_worst_case"`` (fraction 1), ``"fails_midway"`` ((1 + gamma)/2), ``"boundary"``
    (gamma: the two bounds coincide) and ``"holds"`` (gamma/2). Returns
    ``{name: (vfr_fraction, (mdp, pi, nu))}``.
    """
    fractions = {
        "fails_worst_case": 1.0,
        "fails_midway": (1 + gamma) / 2,
        "boundary": gamma,
        "holds": gamma / 2,
    }
    return {name: (v, zhang_comparison_instance(gamma, v, rmax)) for name, v in fractions.items()}
