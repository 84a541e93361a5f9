"""A small tabular-MDP toolkit for checking the paper's theorems exactly.

Conventions (paper, Sec. 2.1 and 3.1):

* ``S`` states, ``A`` actions. ``P`` has shape (S, A, S) with ``P[s, a, s'] = P(s'|s, a)``;
  ``R`` has shape (S, A) with values in [-1, 1] (deterministic rewards); ``mu`` has shape (S,).
* A (stationary) policy is an array ``pi`` of shape (S, A) whose rows are distributions.
* Infinite-horizon values start the discount at t = 0: ``V(s) = E[sum_{t>=0} gamma^t r_t | s_0=s]``
  and ``J = mu @ V`` (the paper's eq. (1) writes ``sum_{t=1}``; Theorem 4 and every proof use
  ``t = 0``, which is what we follow).
* The discounted state distribution carries the (1 - gamma) factor, so it sums to one:
  ``d(s) = (1 - gamma) sum_t gamma^t P(s_t = s)``.
* Finite-horizon returns are ``D = sum_{t=0}^{H-1} gamma^t r_t`` with ``r_t = R(s_t, a_t)``; the
  matching value is ``V_H(s) = E[D | s_0 = s]``.
* Total variation is half the L1 distance: ``TV(p, q) = 0.5 * sum |p - q|``.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

# Tolerance for "rows sum to one" and non-negativity checks.
_PROB_TOL = 1e-9
# Safety cap on the number of atoms / trajectories an exact enumeration may create.
MAX_ATOMS = 2_000_000


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------


def check_gamma(gamma: float) -> float:
    """Return ``gamma`` as a float, or raise ValueError unless it lies in [0, 1)."""
    try:
        g = float(gamma)
    except (TypeError, ValueError) as err:
        raise ValueError(f"gamma must be a number in [0, 1); got {gamma!r}") from err
    if not (0.0 <= g < 1.0):
        raise ValueError(f"gamma must be in [0, 1); got {gamma!r}")
    return g


def check_distribution(p: np.ndarray, name: str, axis: int = -1) -> np.ndarray:
    """Validate that ``p`` holds probability vectors along ``axis`` (finite, >= 0, sum to 1)."""
    arr = np.asarray(p, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    if (arr < -_PROB_TOL).any():
        raise ValueError(f"{name} has negative entries (min {arr.min():.3g})")
    sums = arr.sum(axis=axis)
    bad = np.abs(sums - 1.0) > 1e-8
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0]
        worst = np.atleast_1d(sums)[tuple(idx)]
        where = tuple(int(i) for i in idx)
        raise ValueError(
            f"{name} must sum to 1 along axis {axis}; entry {where} sums to {worst:.12g}"
        )
    return np.clip(arr, 0.0, None)


def check_policy(pi: np.ndarray, n_states: int, n_actions: int) -> np.ndarray:
    """Validate a stochastic policy of shape (S, A)."""
    arr = np.asarray(pi, dtype=np.float64)
    if arr.shape != (n_states, n_actions):
        raise ValueError(
            f"policy must have shape (S, A) = ({n_states}, {n_actions}); got {arr.shape}"
        )
    return check_distribution(arr, "policy rows")


def check_adversary(nu: np.ndarray, n_states: int) -> np.ndarray:
    """Validate an observation adversary ``nu: S -> S`` given as an int array of shape (S,)."""
    arr = np.asarray(nu)
    if arr.shape != (n_states,):
        raise ValueError(f"adversary must have shape (S,) = ({n_states},); got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(
            f"adversary must be an integer array of state indices; got dtype {arr.dtype}"
        )
    if (arr < 0).any() or (arr >= n_states).any():
        raise ValueError(f"adversary entries must be state indices in [0, {n_states}); got {arr}")
    return arr.astype(np.int64)


def check_horizon(horizon: int) -> int:
    h = int(horizon)
    if h != horizon or h < 1:
        raise ValueError(f"horizon must be a positive integer; got {horizon!r}")
    return h


# --------------------------------------------------------------------------------------------
# The MDP
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TabularMDP:
    """A finite discounted MDP with deterministic rewards.

    Attributes:
        P: transition kernel, shape (S, A, S), ``P[s, a, s'] = P(s'|s, a)``; rows sum to 1.
        R: rewards, shape (S, A), values in [-1, 1].
        gamma: discount factor in [0, 1).
        mu: initial state distribution, shape (S,).
    """

    P: np.ndarray
    R: np.ndarray
    gamma: float
    mu: np.ndarray

    def __post_init__(self) -> None:
        P = np.asarray(self.P, dtype=np.float64)
        if P.ndim != 3 or P.shape[0] != P.shape[2]:
            raise ValueError(f"P must have shape (S, A, S); got {P.shape}")
        S, A, _ = P.shape
        if S < 1 or A < 1:
            raise ValueError(f"need at least one state and one action; got P.shape={P.shape}")
        P = check_distribution(P, "P(.|s, a)")
        R = np.asarray(self.R, dtype=np.float64)
        if R.shape != (S, A):
            raise ValueError(f"R must have shape (S, A) = ({S}, {A}); got {R.shape}")
        if not np.isfinite(R).all():
            raise ValueError("R contains NaN or inf")
        if np.abs(R).max() > 1.0 + 1e-12:
            raise ValueError(f"R must lie in [-1, 1]; max |R| = {np.abs(R).max():.6g}")
        mu = np.asarray(self.mu, dtype=np.float64)
        if mu.shape != (S,):
            raise ValueError(f"mu must have shape (S,) = ({S},); got {mu.shape}")
        mu = check_distribution(mu, "mu")
        for name, arr in (("P", P), ("R", R), ("mu", mu)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "gamma", check_gamma(self.gamma))

    @property
    def n_states(self) -> int:
        return int(self.P.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.P.shape[1])

    @property
    def max_abs_reward(self) -> float:
        return float(np.abs(self.R).max())

    def with_transitions(self, P_hat: np.ndarray) -> TabularMDP:
        """The same MDP with the kernel replaced by ``P_hat`` (shape (S, A, S))."""
        P_hat = np.asarray(P_hat, dtype=np.float64)
        if P_hat.shape != self.P.shape:
            raise ValueError(f"P_hat must have shape {self.P.shape}; got {P_hat.shape}")
        return TabularMDP(P_hat, self.R, self.gamma, self.mu)


# --------------------------------------------------------------------------------------------
# Random instances
# --------------------------------------------------------------------------------------------


def random_kernel(
    n_states: int,
    n_actions: int,
    rng: np.random.Generator,
    support: int | None = None,
    concentration: float = 1.0,
) -> np.ndarray:
    """A random transition kernel, shape (S, A, S).

    Args:
        support: if given, each row P(.|s, a) is supported on ``support`` random next states
            (so the kernel has zeros); otherwise every row is a full Dirichlet draw.
        concentration: Dirichlet concentration (small -> peaked rows).
    """
    S, A = int(n_states), int(n_actions)
    k = S if support is None else int(support)
    if not (1 <= k <= S):
        raise ValueError(f"support must be in [1, {S}]; got {support}")
    P = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            idx = rng.choice(S, size=k, replace=False)
            P[s, a, idx] = rng.dirichlet(np.full(k, float(concentration)))
    return P


def random_mdp(
    n_states: int,
    n_actions: int,
    gamma: float,
    rng: np.random.Generator,
    *,
    support: int | None = None,
    concentration: float = 1.0,
    reward_levels: int | None = None,
    initial: str = "random",
) -> TabularMDP:
    """A random MDP seeded by ``rng``.

    Args:
        n_states, n_actions: S and A.
        gamma: discount in [0, 1).
        rng: numpy Generator (all randomness comes from it).
        support: number of reachable next states per (s, a) (None = all); see :func:`random_kernel`.
        concentration: Dirichlet concentration of the transition rows.
        reward_levels: if given (>= 2), rewards are drawn from ``linspace(-1, 1, reward_levels)``,
            which creates ties among trajectory returns; otherwise uniform on [-1, 1].
        initial: ``"random"`` (Dirichlet mu), ``"uniform"``, or ``"single"`` (a point mass).
    """
    if int(n_states) < 1 or int(n_actions) < 1:
        raise ValueError(f"need n_states >= 1 and n_actions >= 1; got {n_states}, {n_actions}")
    gamma = check_gamma(gamma)
    S, A = int(n_states), int(n_actions)
    P = random_kernel(S, A, rng, support=support, concentration=concentration)
    if reward_levels is None:
        R = rng.uniform(-1.0, 1.0, size=(S, A))
    else:
        if int(reward_levels) < 2:
            raise ValueError(f"reward_levels must be >= 2; got {reward_levels}")
        R = rng.choice(np.linspace(-1.0, 1.0, int(reward_levels)), size=(S, A))
    if initial == "random":
        mu = rng.dirichlet(np.ones(S))
    elif initial == "uniform":
        mu = np.full(S, 1.0 / S)
    elif initial == "single":
        mu = np.zeros(S)
        mu[int(rng.integers(S))] = 1.0
    else:
        raise ValueError(f"initial must be 'random', 'uniform' or 'single'; got {initial!r}")
    return TabularMDP(P, R, gamma, mu)


def random_policy(
    n_states: int, n_actions: int, rng: np.random.Generator, concentration: float = 1.0
) -> np.ndarray:
    """A random stochastic policy, shape (S, A), rows ~ Dirichlet(concentration)."""
    if int(n_states) < 1 or int(n_actions) < 1:
        raise ValueError(f"need n_states >= 1 and n_actions >= 1; got {n_states}, {n_actions}")
    return rng.dirichlet(np.full(int(n_actions), float(concentration)), size=int(n_states))


def deterministic_policy(actions: np.ndarray, n_actions: int) -> np.ndarray:
    """One-hot policy of shape (S, A) from an int array ``actions`` of shape (S,)."""
    acts = np.asarray(actions)
    if acts.ndim != 1 or not np.issubdtype(acts.dtype, np.integer):
        raise ValueError(
            f"actions must be a 1-d int array; got shape {acts.shape}, dtype {acts.dtype}"
        )
    if (acts < 0).any() or (acts >= n_actions).any():
        raise ValueError(f"actions must lie in [0, {n_actions}); got {acts}")
    pi = np.zeros((acts.size, int(n_actions)))
    pi[np.arange(acts.size), acts] = 1.0
    return pi


def enumerate_deterministic_policies(
    n_states: int, n_actions: int, max_policies: int = 100_000
) -> Iterator[np.ndarray]:
    """Yield every stationary deterministic policy (A^S of them) as a one-hot (S, A) array."""
    count = int(n_actions) ** int(n_states)
    if count > max_policies:
        raise ValueError(
            f"A^S = {count} deterministic policies exceeds max_policies={max_policies}"
        )
    for acts in itertools.product(range(int(n_actions)), repeat=int(n_states)):
        yield deterministic_policy(np.array(acts, dtype=np.int64), n_actions)


def softmax_policy(theta: np.ndarray) -> np.ndarray:
    """Tabular softmax policy: ``pi(a|s) = exp(theta[s, a]) / sum_b exp(theta[s, b])``; (S, A)."""
    th = np.asarray(theta, dtype=np.float64)
    if th.ndim != 2:
        raise ValueError(f"theta must have shape (S, A); got {th.shape}")
    z = np.exp(th - th.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)


# --------------------------------------------------------------------------------------------
# Exact infinite-horizon evaluation
# --------------------------------------------------------------------------------------------


def policy_transition_matrix(mdp: TabularMDP, pi: np.ndarray) -> np.ndarray:
    """``P_pi[s, s'] = sum_a pi(a|s) P(s'|s, a)``, shape (S, S)."""
    pi = check_policy(pi, mdp.n_states, mdp.n_actions)
    return np.einsum("sa,sat->st", pi, mdp.P)


def policy_reward(mdp: TabularMDP, pi: np.ndarray) -> np.ndarray:
    """``r_pi[s] = sum_a pi(a|s) R(s, a)``, shape (S,)."""
    pi = check_policy(pi, mdp.n_states, mdp.n_actions)
    return (pi * mdp.R).sum(axis=1)


def evaluate_policy(mdp: TabularMDP, pi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact policy evaluation by a linear solve.

    Returns:
        V: shape (S,), ``V = (I - gamma P_pi)^{-1} r_pi``.
        Q: shape (S, A), ``Q(s, a) = R(s, a) + gamma sum_s' P(s'|s, a) V(s')``.
    """
    P_pi = policy_transition_matrix(mdp, pi)
    r_pi = policy_reward(mdp, pi)
    V = np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * P_pi, r_pi)
    Q = mdp.R + mdp.gamma * mdp.P @ V
    return V, Q


def expected_return(mdp: TabularMDP, pi: np.ndarray) -> float:
    """``J(pi) = mu @ V_pi`` (infinite horizon, discount from t = 0)."""
    V, _ = evaluate_policy(mdp, pi)
    return float(mdp.mu @ V)


def discounted_state_distribution(mdp: TabularMDP, pi: np.ndarray) -> np.ndarray:
    """``d(s) = (1 - gamma) sum_t gamma^t P(s_t = s | mu, pi)``, shape (S,); sums to 1."""
    P_pi = policy_transition_matrix(mdp, pi)
    S = mdp.n_states
    d = (1.0 - mdp.gamma) * np.linalg.solve((np.eye(S) - mdp.gamma * P_pi).T, mdp.mu)
    return d


def value_function_range(V: np.ndarray) -> float:
    """VFR = max_s V(s) - min_s V(s) (paper, Definition 2)."""
    v = np.asarray(V, dtype=np.float64)
    if v.ndim != 1 or v.size == 0:
        raise ValueError(f"V must be a non-empty 1-d array; got shape {v.shape}")
    return float(v.max() - v.min())


def tv_distance(p: np.ndarray, q: np.ndarray, axis: int = -1) -> np.ndarray | float:
    """Total variation ``0.5 * sum |p - q|`` along ``axis`` (half the L1 distance)."""
    a = np.asarray(p, dtype=np.float64)
    b = np.asarray(q, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {b.shape}")
    out = 0.5 * np.abs(a - b).sum(axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def max_transition_tv(P: np.ndarray, P_hat: np.ndarray) -> float:
    """``max_{s,a} TV(P(.|s,a), P_hat(.|s,a))``."""
    return float(np.max(tv_distance(P, P_hat, axis=-1)))


# --------------------------------------------------------------------------------------------
# Perturbations and adversaries
# --------------------------------------------------------------------------------------------


def perturb_transitions(
    P: np.ndarray,
    eps: float,
    rng: np.random.Generator,
    *,
    support: int | None = None,
    concentration: float = 1.0,
) -> np.ndarray:
    """Mix ``P`` with another random kernel ``Q`` so that each row is at TV ``eps`` from ``P``.

    ``P_hat(.|s,a) = (1 - w) P(.|s,a) + w Q(.|s,a)`` with ``w = eps / TV(P(.|s,a), Q(.|s,a))``
    (capped at 1), so ``TV(P, P_hat) = min(eps, TV(P, Q))`` row by row, and
    ``max_{s,a} TV = eps`` unless every row of ``Q`` is closer than ``eps``. Mixing never
    removes support unless ``w = 1``.

    Args:
        P: kernel, shape (S, A, S).
        eps: target TV distance in [0, 1].
        support: support size of the rows of ``Q`` (None = full); see :func:`random_kernel`.
    Returns:
        P_hat, shape (S, A, S).
    """
    P = check_distribution(P, "P")
    if P.ndim != 3:
        raise ValueError(f"P must have shape (S, A, S); got {P.shape}")
    if not (0.0 <= float(eps) <= 1.0):
        raise ValueError(f"eps must be in [0, 1]; got {eps}")
    S, A, _ = P.shape
    Q = random_kernel(S, A, rng, support=support, concentration=concentration)
    tv = tv_distance(P, Q, axis=-1)
    w = np.where(tv > 0, np.minimum(float(eps) / np.maximum(tv, 1e-300), 1.0), 0.0)
    P_hat = (1.0 - w[..., None]) * P + w[..., None] * Q
    return P_hat / P_hat.sum(axis=-1, keepdims=True)


def shift_mass_to_worst(P: np.ndarray, V: np.ndarray, eps: float) -> np.ndarray:
    """Adversarial kernel: in every row move ``eps`` mass from the highest-``V`` next states to
    ``argmin V``.

    Each row ends at TV ``min(eps, 1 - P(argmin V|s,a))`` from ``P``. The moved mass can empty
    states that ``P`` reaches (``P_hat = 0 < P``), which is where the importance-ratio form of
    Theorem 1 is undefined.

    Args:
        P: kernel, shape (S, A, S).
        V: values used to rank next states, shape (S,).
        eps: mass to move, in [0, 1].
    Returns:
        P_hat, shape (S, A, S).
    """
    P = check_distribution(P, "P")
    V = np.asarray(V, dtype=np.float64)
    if P.ndim != 3 or V.shape != (P.shape[0],):
        raise ValueError(f"need P of shape (S, A, S) and V of shape (S,); got {P.shape}, {V.shape}")
    if not (0.0 <= float(eps) <= 1.0):
        raise ValueError(f"eps must be in [0, 1]; got {eps}")
    worst = int(np.argmin(V))
    order = [int(i) for i in np.argsort(-V, kind="stable") if int(i) != worst]
    P_hat = P.copy()
    S, A, _ = P.shape
    for s in range(S):
        for a in range(A):
            left = float(eps)
            for nxt in order:
                if left <= 0:
                    break
                take = min(left, P_hat[s, a, nxt])
                P_hat[s, a, nxt] -= take
                P_hat[s, a, worst] += take
                left -= take
    return np.clip(P_hat, 0.0, None)


def random_observation_adversary(n_states: int, rng: np.random.Generator) -> np.ndarray:
    """A random map ``nu: S -> S``, int array of shape (S,)."""
    return rng.integers(0, int(n_states), size=int(n_states)).astype(np.int64)


def greedy_observation_adversary(pi: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``nu(s) = argmin_{s'} sum_a pi(a|s') Q(s, a)``: the observation that makes the agent pick
    the actions that are worst one step ahead for the true state. Int array of shape (S,)."""
    pi = np.asarray(pi, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    if pi.shape != Q.shape:
        raise ValueError(f"pi and Q must both have shape (S, A); got {pi.shape}, {Q.shape}")
    # scores[s, s'] = sum_a Q(s, a) pi(a|s')
    scores = Q @ pi.T
    return np.argmin(scores, axis=1).astype(np.int64)


def perturbed_policy(pi: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """``pi_nu(.|s) = pi(.|nu(s))``, shape (S, A)."""
    pi = np.asarray(pi, dtype=np.float64)
    if pi.ndim != 2:
        raise ValueError(f"pi must have shape (S, A); got {pi.shape}")
    nu = check_adversary(nu, pi.shape[0])
    return pi[nu]


def policy_tv(pi: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """``TV(pi(.|s), pi(.|nu(s)))`` for each state, shape (S,)."""
    return tv_distance(np.asarray(pi, dtype=np.float64), perturbed_policy(pi, nu), axis=1)


# --------------------------------------------------------------------------------------------
# Finite horizon: values, exact return distributions, trajectories, Monte Carlo
# --------------------------------------------------------------------------------------------


def finite_horizon_values(mdp: TabularMDP, pi: np.ndarray, horizon: int) -> np.ndarray:
    """``V_H(s) = E[sum_{t=0}^{H-1} gamma^t r_t | s_0 = s]`` by backward recursion, shape (S,)."""
    H = check_horizon(horizon)
    P_pi = policy_transition_matrix(mdp, pi)
    r_pi = policy_reward(mdp, pi)
    V = np.zeros(mdp.n_states)
    for _ in range(H):
        V = r_pi + mdp.gamma * P_pi @ V
    return V


def _merge_atoms(keys: np.ndarray, values: np.ndarray, probs: np.ndarray, decimals: int):
    """Merge atoms sharing (key, value rounded to ``decimals``); returns merged arrays."""
    rounded = np.round(values, decimals)
    order = np.lexsort((rounded, keys))
    k, r, v, p = keys[order], rounded[order], values[order], probs[order]
    new = np.ones(k.size, dtype=bool)
    new[1:] = (k[1:] != k[:-1]) | (r[1:] != r[:-1])
    starts = np.flatnonzero(new)
    return k[starts], v[starts], np.add.reduceat(p, starts)


def return_distribution(
    mdp: TabularMDP,
    pi: np.ndarray,
    horizon: int,
    initial: np.ndarray | None = None,
    decimals: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact distribution of ``D = sum_{t=0}^{H-1} gamma^t R(s_t, a_t)``.

    A forward dynamic programme over atoms (state, partial return, probability); atoms with the
    same state and the same partial return (to ``decimals`` places) are merged, so ties between
    trajectories are exact atoms of the result.

    Args:
        mdp, pi: the MDP and a policy of shape (S, A).
        horizon: H >= 1.
        initial: start distribution, shape (S,); defaults to ``mdp.mu``.
    Returns:
        values (n,) sorted ascending and their probabilities (n,), summing to 1.
    """
    H = check_horizon(horizon)
    pi = check_policy(pi, mdp.n_states, mdp.n_actions)
    start = mdp.mu if initial is None else check_distribution(initial, "initial")
    if start.shape != (mdp.n_states,):
        raise ValueError(f"initial must have shape ({mdp.n_states},); got {start.shape}")
    S = mdp.n_states
    states = np.flatnonzero(start > 0)
    probs = start[states]
    values = np.zeros(states.size)
    for t in range(H):
        disc = mdp.gamma**t
        # joint[i, a, s'] = p_i pi(a|s_i) P(s'|s_i, a)
        joint = probs[:, None, None] * pi[states][:, :, None] * mdp.P[states]
        new_vals = values[:, None, None] + disc * mdp.R[states][:, :, None]
        new_vals = np.broadcast_to(new_vals, joint.shape)
        nxt = np.broadcast_to(np.arange(S)[None, None, :], joint.shape)
        mask = joint > 0
        if mask.sum() > MAX_ATOMS:
            raise ValueError(f"return distribution would need {mask.sum()} atoms (> {MAX_ATOMS})")
        states, values, probs = _merge_atoms(nxt[mask], new_vals[mask], joint[mask], decimals)
    _, vals, p = _merge_atoms(np.zeros(values.size, dtype=np.int64), values, probs, decimals)
    return vals, p / p.sum()


@dataclass(frozen=True)
class Trajectories:
    """Every trajectory of positive probability over a finite horizon.

    Attributes:
        states: shape (N, H), ``s_0 .. s_{H-1}``.
        actions: shape (N, H), ``a_0 .. a_{H-1}``.
        probs: shape (N,), trajectory probabilities (sum to 1).
        returns: shape (N,), ``D = sum_t gamma^t R(s_t, a_t)``.
    """

    states: np.ndarray
    actions: np.ndarray
    probs: np.ndarray
    returns: np.ndarray


def enumerate_trajectories(mdp: TabularMDP, pi: np.ndarray, horizon: int) -> Trajectories:
    """Enumerate all (s_0, a_0, ..., s_{H-1}, a_{H-1}) with positive probability, without merging.

    The last next state s_H does not affect D and is summed out. Intended for tiny instances
    (the count grows like S (S A)^H).
    """
    H = check_horizon(horizon)
    pi = check_policy(pi, mdp.n_states, mdp.n_actions)
    s0 = np.flatnonzero(mdp.mu > 0)
    hist_s = s0[:, None]
    hist_a = np.zeros((s0.size, 0), dtype=np.int64)
    probs = mdp.mu[s0]
    rets = np.zeros(s0.size)
    for t in range(H):
        cur = hist_s[:, -1]
        # choose the action
        pa = probs[:, None] * pi[cur]  # (n, A)
        idx, act = np.nonzero(pa > 0)
        hist_s, hist_a = hist_s[idx], np.concatenate([hist_a[idx], act[:, None]], axis=1)
        rets = rets[idx] + mdp.gamma**t * mdp.R[cur[idx], act]
        probs = pa[idx, act]
        if t == H - 1:
            break
        ps = probs[:, None] * mdp.P[hist_s[:, -1], act]  # (n, S)
        idx, nxt = np.nonzero(ps > 0)
        if idx.size > MAX_ATOMS:
            raise ValueError(f"{idx.size} trajectories exceed the cap {MAX_ATOMS}")
        hist_s = np.concatenate([hist_s[idx], nxt[:, None]], axis=1)
        hist_a, rets, probs = hist_a[idx], rets[idx], ps[idx, nxt]
    return Trajectories(hist_s, hist_a, probs, rets)


def sample_returns(
    mdp: TabularMDP, pi: np.ndarray, horizon: int, n: int, rng: np.random.Generator
) -> np.ndarray:
    """Monte Carlo: ``n`` independent finite-horizon returns D, shape (n,)."""
    H = check_horizon(horizon)
    pi = check_policy(pi, mdp.n_states, mdp.n_actions)
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1; got {n}")
    S, A = mdp.n_states, mdp.n_actions
    pi_cdf = np.cumsum(pi, axis=1)
    P_cdf = np.cumsum(mdp.P, axis=2)
    s = np.minimum(np.searchsorted(np.cumsum(mdp.mu), rng.random(n), side="right"), S - 1)
    D = np.zeros(n)
    for t in range(H):
        a = np.minimum((rng.random(n)[:, None] >= pi_cdf[s]).sum(axis=1), A - 1)
        D += mdp.gamma**t * mdp.R[s, a]
        s = np.minimum((rng.random(n)[:, None] >= P_cdf[s, a]).sum(axis=1), S - 1)
    return D


def return_range(mdp: TabularMDP, horizon: int) -> tuple[float, float]:
    """Smallest and largest finite-horizon return of any trajectory that any policy can produce.

    A min-plus / max-plus dynamic programme over all actions and all transitions with positive
    probability, from states with ``mu > 0``. The maximum is the tightest valid ``M`` of
    Theorem 4 over all policies.
    """
    H = check_horizon(horizon)
    reach = mdp.P > 0  # (S, A, S)
    hi = np.zeros(mdp.n_states)
    lo = np.zeros(mdp.n_states)
    for _ in range(H):
        # value of being in s with k steps to go: R(s, a) + gamma * best over reachable s'
        nxt_hi = np.where(reach, hi[None, None, :], -np.inf).max(axis=2)
        nxt_lo = np.where(reach, lo[None, None, :], np.inf).min(axis=2)
        hi = (mdp.R + mdp.gamma * nxt_hi).max(axis=1)
        lo = (mdp.R + mdp.gamma * nxt_lo).min(axis=1)
    support = mdp.mu > 0
    return float(lo[support].min()), float(hi[support].max())
