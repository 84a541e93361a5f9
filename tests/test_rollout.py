"""The shared rollout/advantage core against direct computations."""

import numpy as np
import pytest
import torch

from paper_repro.envs import EnvBatch
from paper_repro.nets import Critic, GaussianActor
from paper_repro.rollout import collect_rollout, evaluate_values, gae_advantages, next_values


def direct_gae(rew, val, nxt, end, gamma, lam):
    """A_t = sum_l (gamma lam)^l delta_{t+l} within the path; R_t = sum_l gamma^l r_{t+l} + boot."""
    e_n, t_n = rew.shape
    adv, ret = np.zeros_like(rew), np.zeros_like(rew)
    for e in range(e_n):
        for t in range(t_n):
            a, r, k = 0.0, 0.0, t
            while True:
                delta = rew[e, k] + gamma * nxt[e, k] - val[e, k]
                a += (gamma * lam) ** (k - t) * delta
                r += gamma ** (k - t) * rew[e, k]
                if end[e, k]:
                    r += gamma ** (k - t + 1) * nxt[e, k]
                    break
                k += 1
            adv[e, t], ret[e, t] = a, r
    return adv, ret


@pytest.mark.parametrize("seed", range(20))
def test_gae_matches_direct_sums(seed):
    rng = np.random.default_rng(seed)
    e_n, t_n = rng.integers(1, 4), rng.integers(1, 15)
    rew, val = rng.normal(size=(e_n, t_n)), rng.normal(size=(e_n, t_n))
    end = rng.random((e_n, t_n)) < 0.25
    end[:, -1] = True
    nxt = np.zeros((e_n, t_n))
    nxt[:, :-1] = val[:, 1:]
    boot = rng.normal(size=(e_n, t_n))
    terminal = end & (rng.random((e_n, t_n)) < 0.5)
    nxt[end] = boot[end]
    nxt[terminal] = 0.0
    gamma, lam = rng.uniform(0.8, 0.999), rng.uniform(0.5, 1.0)
    adv, ret = gae_advantages(rew, val, nxt, end, gamma, lam)
    adv_d, ret_d = direct_gae(rew, val, nxt, end, gamma, lam)
    np.testing.assert_allclose(adv, adv_d, atol=1e-10)
    np.testing.assert_allclose(ret, ret_d, atol=1e-10)


def test_gae_with_lambda_one_and_exact_values_gives_zero_advantage():
    # Deterministic rewards, V = true discounted return-to-go: every TD error is 0.
    gamma, rew = 0.9, np.ones((1, 5))
    val = np.array([[sum(gamma**k for k in range(5 - t)) for t in range(5)]])
    end = np.zeros((1, 5), dtype=bool)
    end[0, -1] = True
    nxt = np.zeros((1, 5))
    nxt[0, :-1] = val[0, 1:]
    adv, ret = gae_advantages(rew, val, nxt, end, gamma, 1.0)
    np.testing.assert_allclose(adv, 0.0, atol=1e-12)
    np.testing.assert_allclose(ret, val, atol=1e-12)


def test_rollout_bookkeeping_on_hopper():
    envs = EnvBatch("Hopper-v5", num_envs=3, seed=1, max_episode_steps=50)
    torch.manual_seed(0)
    actor = GaussianActor(envs.spec.obs_dim, envs.spec.act_dim, (16,), "tanh", -0.5)
    critic = Critic(envs.spec.obs_dim, (16,), "tanh")
    ro = collect_rollout(actor, envs, 120, np.random.default_rng(0))
    evaluate_values(ro, critic)
    assert ro.obs.shape == (3, 120, envs.spec.obs_dim) and ro.steps == 360
    # Every step belongs to exactly one path; paths tile each copy's steps without gaps.
    for e in range(3):
        paths = sorted((tr for tr in ro.trajectories if tr.env == e), key=lambda tr: tr.start)
        assert paths[0].start == 0 and paths[-1].end == 119
        for a, b in zip(paths, paths[1:], strict=False):
            assert b.start == a.end + 1
        for tr in paths:
            assert np.all(ro.traj_id[e, tr.start : tr.end + 1] == ro.trajectories.index(tr))
            assert ro.rew[e, tr.start : tr.end + 1].sum() == pytest.approx(tr.ret)
            assert ro.return_so_far[e, tr.start] == 0.0
            assert tr.length <= 50
            if not tr.complete:
                assert tr.end == 119  # only the epoch end cuts a path
    # Time-limit truncations and cuts are bootstrapped with V(final obs); terminal states with 0.
    nxt = next_values(ro)
    for (e, t), v in zip(ro.boot_index, ro.boot_val, strict=True):
        assert nxt[e, t] == v and not ro.terminated[e, t]
    assert np.all(nxt[ro.terminated] == 0.0)
    complete = ro.complete_returns()
    assert len(complete) == sum(tr.complete for tr in ro.trajectories) > 0
    envs.close()


def test_same_seed_same_rollout():
    def run():
        envs = EnvBatch("Hopper-v5", num_envs=2, seed=3, max_episode_steps=40)
        torch.manual_seed(0)
        actor = GaussianActor(envs.spec.obs_dim, envs.spec.act_dim, (8,), "tanh", -0.5)
        ro = collect_rollout(actor, envs, 60, np.random.default_rng(7))
        envs.close()
        return ro

    a, b = run(), run()
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.rew, b.rew)
