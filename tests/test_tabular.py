"""The tabular toolkit against independent computations: explicit loops, value iteration,
power series, brute-force trajectory enumeration with itertools, and Monte Carlo."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paper_repro import risk
from paper_repro import tabular as tab

# ---------------------------------------------------------------------------------------------
# Independent reference implementations (plain loops, no linear solves)
# ---------------------------------------------------------------------------------------------


def value_iteration(mdp, pi, tol=1e-14, max_iter=100_000):
    """Iterate the Bellman expectation backup with explicit loops until it stops moving."""
    S, A = pi.shape
    V = np.zeros(S)
    for _ in range(max_iter):
        new = np.zeros(S)
        for s in range(S):
            for a in range(A):
                nxt = sum(mdp.P[s, a, t] * V[t] for t in range(S))
                new[s] += pi[s, a] * (mdp.R[s, a] + mdp.gamma * nxt)
        if np.max(np.abs(new - V)) < tol:
            return new
        V = new
    raise AssertionError("value iteration did not converge")


def power_series_state_distribution(mdp, pi, n_terms):
    """(1 - gamma) sum_t gamma^t P(s_t = .) by propagating the marginal step by step."""
    S, A = pi.shape
    marg = mdp.mu.copy()
    d = np.zeros(S)
    for t in range(n_terms):
        d += (1 - mdp.gamma) * mdp.gamma**t * marg
        nxt = np.zeros(S)
        for s in range(S):
            for a in range(A):
                nxt += marg[s] * pi[s, a] * mdp.P[s, a]
        marg = nxt
    return d


def brute_force_return_distribution(mdp, pi, H):
    """Every sequence (s_0, a_0, ..., s_{H-1}, a_{H-1}) by itertools.product; merged by value."""
    S, A = pi.shape
    out = {}
    for seq in itertools.product(range(S), range(A), repeat=H):
        states, actions = seq[0::2], seq[1::2]
        p = mdp.mu[states[0]]
        D = 0.0
        for t in range(H):
            p *= pi[states[t], actions[t]]
            D += mdp.gamma**t * mdp.R[states[t], actions[t]]
            if t + 1 < H:
                p *= mdp.P[states[t], actions[t], states[t + 1]]
        if p > 0:
            key = round(D, 9)
            out[key] = out.get(key, 0.0) + p
    vals = np.array(sorted(out))
    return vals, np.array([out[v] for v in vals])


def small_instance(seed, S=3, A=2, gamma=0.9, **kw):
    rng = np.random.default_rng(seed)
    mdp = tab.random_mdp(S, A, gamma, rng, **kw)
    return mdp, tab.random_policy(S, A, rng), rng


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------


def valid_parts():
    P = np.full((2, 2, 2), 0.5)
    R = np.zeros((2, 2))
    return P, R, 0.9, np.array([0.5, 0.5])


@pytest.mark.parametrize("gamma", [1.0, -0.1, 1.5, float("nan"), "x"])
def test_gamma_outside_unit_interval_is_rejected(gamma):
    P, R, _, mu = valid_parts()
    with pytest.raises(ValueError, match="gamma"):
        tab.TabularMDP(P, R, gamma, mu)


def test_gamma_zero_is_allowed():
    P, R, _, mu = valid_parts()
    assert tab.TabularMDP(P, R, 0.0, mu).gamma == 0.0


def test_invalid_mdp_parts_raise_clear_errors():
    P, R, g, mu = valid_parts()
    with pytest.raises(ValueError, match="shape"):
        tab.TabularMDP(P[:, :, :1], R, g, mu)
    bad = P.copy()
    bad[0, 1] = [0.7, 0.7]
    with pytest.raises(ValueError, match="sum to 1"):
        tab.TabularMDP(bad, R, g, mu)
    neg = P.copy()
    neg[1, 0] = [1.5, -0.5]
    with pytest.raises(ValueError, match="negative"):
        tab.TabularMDP(neg, R, g, mu)
    with pytest.raises(ValueError, match="R must have shape"):
        tab.TabularMDP(P, R[:1], g, mu)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        tab.TabularMDP(P, R + 2, g, mu)
    with pytest.raises(ValueError, match="mu"):
        tab.TabularMDP(P, R, g, np.array([0.2, 0.2]))
    with pytest.raises(ValueError, match="mu must have shape"):
        tab.TabularMDP(P, R, g, np.ones(3) / 3)


def test_mdp_arrays_are_read_only_copies():
    P, R, g, mu = valid_parts()
    mdp = tab.TabularMDP(P, R, g, mu)
    P[0, 0, 0] = 0.9
    assert mdp.P[0, 0, 0] == 0.5
    with pytest.raises(ValueError):
        mdp.P[0, 0, 0] = 0.1


def test_policy_and_adversary_validation():
    mdp = tab.TabularMDP(*valid_parts())
    with pytest.raises(ValueError, match="shape"):
        tab.evaluate_policy(mdp, np.full((3, 2), 0.5))
    with pytest.raises(ValueError, match="sum to 1"):
        tab.evaluate_policy(mdp, np.full((2, 2), 0.6))
    with pytest.raises(ValueError, match="state indices"):
        tab.perturbed_policy(np.full((2, 2), 0.5), np.array([0, 2]))
    with pytest.raises(ValueError, match="integer"):
        tab.perturbed_policy(np.full((2, 2), 0.5), np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="horizon"):
        tab.return_distribution(mdp, np.full((2, 2), 0.5), 0)
    with pytest.raises(ValueError, match="eps"):
        tab.perturb_transitions(mdp.P, 1.5, np.random.default_rng(0))


def test_exact_enumeration_refuses_huge_instances(monkeypatch):
    mdp, pi, _ = small_instance(0)
    monkeypatch.setattr(tab, "MAX_ATOMS", 10)
    with pytest.raises(ValueError, match="atoms"):
        tab.return_distribution(mdp, pi, 4)
    with pytest.raises(ValueError, match="trajectories"):
        tab.enumerate_trajectories(mdp, pi, 4)


# ---------------------------------------------------------------------------------------------
# Random instances
# ---------------------------------------------------------------------------------------------


def test_random_mdp_is_seeded_and_respects_options():
    a = tab.random_mdp(5, 3, 0.9, np.random.default_rng(7), support=2, reward_levels=3)
    b = tab.random_mdp(5, 3, 0.9, np.random.default_rng(7), support=2, reward_levels=3)
    np.testing.assert_array_equal(a.P, b.P)
    np.testing.assert_array_equal(a.R, b.R)
    assert ((a.P > 0).sum(axis=2) <= 2).all()
    assert set(np.unique(a.R)) <= {-1.0, 0.0, 1.0}
    single = tab.random_mdp(4, 2, 0.5, np.random.default_rng(0), initial="single")
    assert sorted(single.mu) == [0.0, 0.0, 0.0, 1.0]
    pi = tab.random_policy(5, 3, np.random.default_rng(1))
    assert pi.shape == (5, 3) and np.allclose(pi.sum(axis=1), 1.0) and (pi > 0).all()


def test_deterministic_policy_enumeration_covers_every_action_choice():
    pols = list(tab.enumerate_deterministic_policies(3, 2))
    assert len(pols) == 8
    keys = {tuple(p.argmax(axis=1)) for p in pols}
    assert keys == set(itertools.product(range(2), repeat=3))
    assert all(np.array_equal(p.sum(axis=1), np.ones(3)) for p in pols)
    with pytest.raises(ValueError, match="exceeds"):
        list(tab.enumerate_deterministic_policies(20, 3))


def test_softmax_policy_rows_are_normalised_exponentials():
    theta = np.array([[0.0, np.log(3.0)], [1000.0, 1000.0]])
    pi = tab.softmax_policy(theta)
    np.testing.assert_allclose(pi, [[0.25, 0.75], [0.5, 0.5]])


# ---------------------------------------------------------------------------------------------
# Exact evaluation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_value_matches_value_iteration_and_q_is_consistent(seed):
    rng = np.random.default_rng(seed)
    S, A = int(rng.integers(2, 6)), int(rng.integers(2, 4))
    mdp = tab.random_mdp(S, A, float(rng.choice([0.0, 0.5, 0.9])), rng, support=2)
    pi = tab.random_policy(S, A, rng)
    V, Q = tab.evaluate_policy(mdp, pi)
    np.testing.assert_allclose(V, value_iteration(mdp, pi), atol=1e-11)
    np.testing.assert_allclose((pi * Q).sum(axis=1), V, atol=1e-12)
    assert tab.expected_return(mdp, pi) == pytest.approx(mdp.mu @ V, abs=1e-14)


@pytest.mark.parametrize("seed", range(8))
def test_discounted_state_distribution_matches_power_series(seed):
    rng = np.random.default_rng(100 + seed)
    S, A = int(rng.integers(2, 7)), int(rng.integers(1, 4))
    gamma = float(rng.choice([0.0, 0.5, 0.9]))
    mdp = tab.random_mdp(S, A, gamma, rng)
    pi = tab.random_policy(S, A, rng)
    d = tab.discounted_state_distribution(mdp, pi)
    assert d.sum() == pytest.approx(1.0, abs=1e-12)
    assert (d >= -1e-15).all()
    np.testing.assert_allclose(d, power_series_state_distribution(mdp, pi, 400), atol=1e-12)
    # J = E_{s~d}[r_pi(s)] / (1 - gamma): an identity independent of the value solve
    r_pi = (pi * mdp.R).sum(axis=1)
    assert d @ r_pi / (1 - gamma) == pytest.approx(tab.expected_return(mdp, pi), abs=1e-12)


def test_discounted_state_distribution_matches_monte_carlo():
    mdp, pi, rng = small_instance(3, S=3, A=2, gamma=0.8)
    d = tab.discounted_state_distribution(mdp, pi)
    # s_T with T ~ Geometric(1 - gamma) on {0, 1, ...} has law d
    n = 40_000
    T = rng.geometric(1 - mdp.gamma, size=n) - 1
    counts = np.zeros(3)
    P_pi = tab.policy_transition_matrix(mdp, pi)
    cdf_mu, cdf_P = np.cumsum(mdp.mu), np.cumsum(P_pi, axis=1)
    s = np.minimum(np.searchsorted(cdf_mu, rng.random(n), side="right"), 2)
    for t in range(T.max() + 1):
        done = T == t
        np.add.at(counts, s[done], 1)
        u = rng.random(n)
        s = np.minimum((u[:, None] >= cdf_P[s]).sum(axis=1), 2)
    freq = counts / n
    se = np.sqrt(d * (1 - d) / n)
    assert np.all(np.abs(freq - d) < 5 * se + 1e-12)


def test_vfr_and_tv_against_definitions():
    assert tab.value_function_range(np.array([3.0, -1.0, 2.0])) == 4.0
    rng = np.random.default_rng(0)
    for _ in range(20):
        p, q = rng.dirichlet(np.ones(5)), rng.dirichlet(np.ones(5))
        # TV = max over events |p(E) - q(E)|
        best = max(
            abs(p[list(E)].sum() - q[list(E)].sum())
            for r in range(6)
            for E in itertools.combinations(range(5), r)
        )
        assert tab.tv_distance(p, q) == pytest.approx(best, abs=1e-12)
    assert tab.tv_distance(np.array([1.0, 0.0]), np.array([0.0, 1.0])) == 1.0


# ---------------------------------------------------------------------------------------------
# Perturbations and adversaries
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("eps", [0.0, 0.01, 0.1, 0.25])
def test_mixing_perturbation_has_the_requested_tv(eps):
    rng = np.random.default_rng(5)
    mdp = tab.random_mdp(6, 3, 0.9, rng)
    # a deterministic Q row is at TV = 1 - P(j|s,a) >= 1 - max P; make sure that exceeds eps
    assert 1 - mdp.P.max() >= eps
    P_hat = tab.perturb_transitions(mdp.P, eps, rng, support=1)
    np.testing.assert_allclose(P_hat.sum(axis=2), 1.0, atol=1e-12)
    tv = tab.tv_distance(mdp.P, P_hat, axis=-1)
    np.testing.assert_allclose(tv, eps, atol=1e-12)
    assert tab.max_transition_tv(mdp.P, P_hat) == pytest.approx(eps, abs=1e-12)


def test_shift_mass_to_worst_moves_mass_to_argmin_within_eps():
    rng = np.random.default_rng(6)
    mdp = tab.random_mdp(5, 2, 0.9, rng)
    V = rng.normal(size=5)
    for eps in (0.05, 0.3, 1.0):
        P_hat = tab.shift_mass_to_worst(mdp.P, V, eps)
        worst = int(np.argmin(V))
        np.testing.assert_allclose(P_hat.sum(axis=2), 1.0, atol=1e-12)
        assert (P_hat >= 0).all()
        tv = tab.tv_distance(mdp.P, P_hat, axis=-1)
        expected = np.minimum(eps, 1 - mdp.P[:, :, worst])
        np.testing.assert_allclose(tv, expected, atol=1e-12)
        np.testing.assert_allclose(P_hat[:, :, worst] - mdp.P[:, :, worst], expected, atol=1e-12)
        # the expected next value can only go down
        assert np.all(P_hat @ V <= mdp.P @ V + 1e-12)


def test_observation_adversaries():
    rng = np.random.default_rng(8)
    pi = tab.random_policy(4, 3, rng)
    nu = np.array([2, 2, 0, 3])
    pi_nu = tab.perturbed_policy(pi, nu)
    for s in range(4):
        np.testing.assert_array_equal(pi_nu[s], pi[nu[s]])
    assert tab.policy_tv(pi, np.arange(4)).max() == 0.0
    Q = rng.normal(size=(4, 3))
    greedy = tab.greedy_observation_adversary(pi, Q)
    for s in range(4):
        scores = [sum(pi[o, a] * Q[s, a] for a in range(3)) for o in range(4)]
        assert greedy[s] == int(np.argmin(scores))
    nu_r = tab.random_observation_adversary(4, rng)
    assert nu_r.shape == (4,) and nu_r.min() >= 0 and nu_r.max() < 4


# ---------------------------------------------------------------------------------------------
# Finite horizon
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_return_distribution_matches_brute_force_enumeration(seed):
    rng = np.random.default_rng(200 + seed)
    S, A, H = int(rng.integers(2, 4)), 2, int(rng.integers(1, 4))
    mdp = tab.random_mdp(S, A, 0.9, rng, reward_levels=3 if seed % 2 else None, support=2)
    pi = tab.random_policy(S, A, rng)
    vals, probs = tab.return_distribution(mdp, pi, H)
    bv, bp = brute_force_return_distribution(mdp, pi, H)
    np.testing.assert_allclose(vals, bv, atol=1e-9)
    np.testing.assert_allclose(probs, bp, atol=1e-12)
    assert probs.sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_return_distribution_mean_is_finite_horizon_value(seed):
    mdp, pi, _ = small_instance(300 + seed, S=3, A=2, gamma=0.95)
    H = 4
    vals, probs = tab.return_distribution(mdp, pi, H)
    VH = tab.finite_horizon_values(mdp, pi, H)
    assert vals @ probs == pytest.approx(mdp.mu @ VH, abs=1e-12)
    # per start state: E[D | s_0 = s] = V_H(s)
    for s in range(3):
        v_s, p_s = tab.return_distribution(mdp, pi, H, initial=np.eye(3)[s])
        assert v_s @ p_s == pytest.approx(VH[s], abs=1e-12)
    # and the unmerged trajectory enumeration agrees
    tr = tab.enumerate_trajectories(mdp, pi, H)
    assert tr.probs.sum() == pytest.approx(1.0, abs=1e-12)
    assert tr.probs @ tr.returns == pytest.approx(mdp.mu @ VH, abs=1e-12)
    assert tr.states.shape == tr.actions.shape == (tr.probs.size, H)
    for q in (0.1, 0.5, 0.9):
        assert risk.lower_tail_mean(tr.returns, q, tr.probs) == pytest.approx(
            risk.lower_tail_mean(vals, q, probs), abs=1e-12
        )


def test_finite_horizon_value_converges_to_infinite_horizon():
    mdp, pi, _ = small_instance(9, gamma=0.7)
    V, _ = tab.evaluate_policy(mdp, pi)
    np.testing.assert_allclose(tab.finite_horizon_values(mdp, pi, 200), V, atol=1e-13)
    V1 = tab.finite_horizon_values(mdp, pi, 1)
    np.testing.assert_allclose(V1, (pi * mdp.R).sum(axis=1), atol=1e-15)


def test_monte_carlo_returns_agree_with_exact_distribution():
    mdp, pi, rng = small_instance(10, S=3, A=2, gamma=0.9)
    H = 4
    vals, probs = tab.return_distribution(mdp, pi, H)
    D = tab.sample_returns(mdp, pi, H, 40_000, rng)
    mean, sd = vals @ probs, np.sqrt(probs @ (vals - vals @ probs) ** 2)
    assert abs(D.mean() - mean) < 5 * sd / np.sqrt(D.size)
    med = vals[np.searchsorted(np.cumsum(probs), 0.5)]
    p_le = probs[vals <= med].sum()
    assert abs((D <= med + 1e-12).mean() - p_le) < 5 * np.sqrt(p_le * (1 - p_le) / D.size)


def test_return_range_matches_brute_force_over_all_action_sequences():
    rng = np.random.default_rng(11)
    for _ in range(5):
        mdp = tab.random_mdp(3, 2, 0.8, rng, support=2)
        H = 3
        uniform = np.full((3, 2), 0.5)  # every action has positive probability
        tr = tab.enumerate_trajectories(mdp, uniform, H)
        lo, hi = tab.return_range(mdp, H)
        assert lo == pytest.approx(tr.returns.min(), abs=1e-12)
        assert hi == pytest.approx(tr.returns.max(), abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 5), st.integers(1, 3))
def test_random_instances_are_valid_and_d_is_a_distribution(seed, S, A):
    rng = np.random.default_rng(seed)
    mdp = tab.random_mdp(S, A, float(rng.uniform(0, 0.99)), rng)
    pi = tab.random_policy(S, A, rng)
    d = tab.discounted_state_distribution(mdp, pi)
    assert d.sum() == pytest.approx(1.0, abs=1e-10) and (d > -1e-12).all()
    V, _ = tab.evaluate_policy(mdp, pi)
    assert np.abs(V).max() <= mdp.max_abs_reward / (1 - mdp.gamma) + 1e-9
