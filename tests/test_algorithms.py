"""Units of the algorithms: TRPO's CG, the CVaR Lagrangian's eta/lambda/theta updates, the
authors'-code penalty; and the risky-choice behaviour test (PPO risky, CPPO safe)."""

import numpy as np
import pytest
import torch

import toy_envs  # noqa: F401  (registers the toy tasks)
from paper_repro.algos.cppo_code import per_step_penalty, whole_buffer_multiplicity
from paper_repro.algos.trpo import conjugate_gradient
from paper_repro.config import make_config
from paper_repro.cvar_lagrangian import CVaRLagrangian, step_weights_from
from paper_repro.nets import GaussianActor
from paper_repro.risk import lower_tail_var
from paper_repro.rollout import Trajectory
from paper_repro.train import load_policy, train


@pytest.mark.parametrize("seed", range(5))
def test_conjugate_gradient_matches_direct_solve(seed):
    g = torch.Generator().manual_seed(seed)
    n = 12
    m = torch.randn(n, n, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(n, dtype=torch.float64)
    b = torch.randn(n, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=n)  # exact in n steps (in exact arithmetic)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), atol=1e-6, rtol=1e-6)


def cvar(**kw):
    return CVaRLagrangian(make_config("cppo", kw))


def test_eta_update_converges_to_the_lower_quantile_of_a_fixed_distribution():
    rng = np.random.default_rng(0)
    lag = cvar(alpha=0.9, eta_lr=0.5, lambda_lr=1e-12, lambda_init=1.0, eta_init=0.0)
    pop = rng.normal(100.0, 50.0, size=200_000)
    target = lower_tail_var(pop, 0.9)  # the (1 - alpha) = 10% quantile, about 36
    history = []
    for _ in range(6000):
        d = rng.choice(pop, 64)
        lag.state.beta = 0.0
        lag.end_epoch(d)
        history.append(lag.state.eta)
    late = np.mean(history[-2000:])
    assert abs(late - target) < 4.0, (late, target)
    assert abs(history[0] - target) > 30  # it started far away


def test_lambda_grows_while_violated_and_never_goes_negative():
    lag = cvar(alpha=0.9, lambda_lr=0.01, lambda_init=0.2, eta_init=0.0, beta_init=50.0)
    d = np.linspace(-100, 100, 50)
    lams = []
    for _ in range(20):
        lag.state.beta = 50.0  # keep beta fixed (end_epoch would reset it from the returns)
        lag.state.eta = 0.0
        g = lag.grad_lambda(d)
        assert g > 0  # -CVaR of these returns is far below beta = 50: constraint violated
        lag.end_epoch(d)
        lams.append(lag.state.lam)
    assert np.all(np.diff(lams) > 0)
    # Satisfied constraint (beta far below the returns): lambda decreases to exactly 0 and stays.
    for _ in range(500):
        lag.state.beta, lag.state.eta = -1000.0, 0.0
        lag.end_epoch(d)
        assert lag.state.lam >= 0.0
    assert lag.state.lam == 0.0


def test_cvar_penalty_gradient_equals_the_papers_formula():
    torch.manual_seed(0)
    actor = GaussianActor(3, 2, (8,), "tanh", -0.5)
    lengths = [4, 2, 5, 3]  # the last trajectory is cut (incomplete): it must get no weight
    trajs, start = [], 0
    for i, n in enumerate(lengths):
        trajs.append(Trajectory(0, start, start + n - 1, 0.0, complete=i < 3, terminated=False))
        start += n
    traj_id = np.concatenate([[i] * n for i, n in enumerate(lengths)])[None, :]
    obs, act = torch.randn(sum(lengths), 3), torch.randn(sum(lengths), 2)
    returns = np.array([10.0, -5.0, 3.0])
    lag = cvar(alpha=0.8, lambda_init=0.7, eta_init=4.0, beta_init=0.0)
    w = lag.trajectory_weights(returns)
    np.testing.assert_allclose(w, 0.7 / 0.2 * np.maximum(4.0 - returns, 0.0))
    steps = torch.as_tensor(step_weights_from(traj_id, trajs, w).reshape(-1), dtype=torch.float32)
    loss = lag.penalty_loss(actor.log_prob(obs, act), steps, num_trajectories=3)
    got = torch.autograd.grad(loss, list(actor.parameters()))
    # Paper: (1/N) sum_i grad log P(xi_i) * lambda/(1-alpha) (eta - D_i)^+ over complete paths.
    expected = [torch.zeros_like(p) for p in actor.parameters()]
    for i, tr in enumerate(trajs[:3]):
        sl = slice(tr.start, tr.end + 1)
        g = torch.autograd.grad(actor.log_prob(obs[sl], act[sl]).sum(), list(actor.parameters()))
        for acc, gi in zip(expected, g, strict=True):
            acc += float(w[i]) / 3 * gi
    for a, b in zip(got, expected, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_cppo_code_penalty_and_whole_buffer_bug_multiplicity():
    cfg = make_config("cppo-code", {"env_id": "Hopper-v5"})
    assert cfg.gamma == 0.999 and cfg.beta == 2500  # the authors' per-env settings
    est, val = np.array([0.0, 5.0, 20.0]), np.array([100.0, -10.0, 1.0])
    u = per_step_penalty(est, val, nu=10.0, lam=2.0, cfg=cfg)
    raw = cfg.delay * 2.0 / (1 - cfg.alpha) * np.array([10.0, 5.0, 0.0])
    np.testing.assert_allclose(u, np.minimum(raw, np.abs(val) * cfg.cvar_clip_ratio))

    class R:  # the two fields the multiplicity needs
        trajectories = [
            Trajectory(0, 0, 1, 0, True, True),
            Trajectory(0, 2, 4, 0, False, False),
            Trajectory(1, 0, 2, 0, True, True),
            Trajectory(1, 3, 4, 0, False, False),
        ]
        traj_id = np.array([[0, 0, 1, 1, 1], [2, 2, 2, 3, 3]])

    # One long buffer in copy-major order: paths 0,1,2,3 are subtracted 4,3,2,1 times.
    np.testing.assert_array_equal(whole_buffer_multiplicity(R), [[4, 4, 3, 3, 3], [2, 2, 2, 1, 1]])


def risky_fraction(run_dir) -> float:
    tensors, _, _ = load_policy(run_dir / "policy_final.safetensors")
    actor = GaussianActor(1, 1, (16,), "tanh", -0.5)
    actor.load_state_dict({k[3:]: v for k, v in tensors.items() if k.startswith("pi.")})
    with torch.no_grad():
        d = actor.distribution(torch.zeros(1, 1))
        # P(a > 0) under the Gaussian policy at the (constant) observation.
        return float(1 - d.cdf(torch.zeros(1, 1)).item())


@pytest.mark.parametrize("algo, expect_risky", [("ppo", True), ("cppo", False)])
def test_risky_choice_ppo_takes_the_risk_cppo_avoids_it(tmp_path, algo, expect_risky):
    common = {
        "steps_per_epoch": 800,
        "num_envs": 4,
        "max_ep_len": 1,
        "hidden": "16",
        "checkpoint_every": 100,
    }
    if algo == "cppo":
        common["eta_lr"] = 0.05  # eta has the units of a return: this task's returns are O(1)
    train(
        algo,
        env_id="toy_envs:RiskyChoice-v0",
        seed=0,
        total_steps=800 * 40,
        out=tmp_path,
        overrides=common,
        progress_bar=False,
    )
    p = risky_fraction(tmp_path)
    if expect_risky:
        assert p > 0.9, f"{algo} should prefer the higher-mean risky option; P(risky) = {p:.3f}"
    else:
        assert p < 0.1, (
            f"{algo} should prefer the safe option under the CVaR constraint; P(risky) = {p:.3f}"
        )
