"""Units of the algorithms: TRPO's CG, the CVaR Lagrangian's eta/lambda/theta updates, the
authors'-code penalty; and the risky-choice behaviour test (PPO risky, CPPO safe)."""

import copy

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
from paper_repro.runfolder import load_policy
from paper_repro.train import train


@pytest.mark.parametrize("seed", range(5))
def test_conjugate_gradient_matches_direct_solve(seed):
    g = torch.Generator().manual_seed(seed)
    n = 12
    m = torch.randn(n, n, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(n, dtype=torch.float64)
    b = torch.randn(n, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=n)  # exact in n steps (in exact arithmetic)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), atol=1e-6, rtol=1e-6)


def _hopper_rollout(algo_class, cfg):
    """A fresh algorithm (networks seeded 0) and one epoch of its policy on Hopper-v5, with
    ``cfg``'s copies and steps."""
    from paper_repro.envs import env_spec, make_env
    from paper_repro.fastenv import make_env_batch
    from paper_repro.rollout import collect_rollout

    probe = make_env("Hopper-v5")
    spec = env_spec(probe)
    probe.close()
    torch.manual_seed(0)
    algo = algo_class(cfg, spec)
    envs = make_env_batch("Hopper-v5", cfg.num_envs, 0, cfg.max_ep_len)
    try:
        ro = collect_rollout(algo.actor, envs, cfg.steps_per_env, np.random.default_rng(0))
    finally:
        envs.close()
    return algo, ro


def _mean_and_std(actor: GaussianActor, obs: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """The policy's means (B, A) and standard deviations (A,) in float64 (a double copy)."""
    net = copy.deepcopy(actor).double()
    with torch.no_grad():
        mu = net.mu_net(obs.double()).numpy()
    return mu, np.exp(net.log_std.detach().numpy())


def _gaussian_kl(m0, s0, m1, s1) -> float:
    """Mean over states of KL(N(m0, s0^2) || N(m1, s1^2)), closed form, summed over dims."""
    per_dim = np.log(s1 / s0) + (s0**2 + (m0 - m1) ** 2) / (2 * s1**2) - 0.5
    return float(per_dim.sum(-1).mean())


def _gaussian_logp(act: np.ndarray, mu: np.ndarray, std: np.ndarray) -> np.ndarray:
    z = (act - mu) / std
    return (-0.5 * z**2 - np.log(std) - 0.5 * np.log(2 * np.pi)).sum(-1)


def _synthetic_batch(actor: GaussianActor, n: int = 256, seed: int = 1):
    """States, actions drawn from ``actor`` (so the ratio starts at 1) and advantages that
    favour actions near the mean, -||eps||^2 standardised: a narrower policy is better."""
    from paper_repro.rollout import TrainBatch

    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, actor.mu_net[0].in_features, generator=g)
    with torch.no_grad():
        d = actor.distribution(obs)
        eps = torch.randn(d.loc.shape, generator=g)
        act = d.loc + d.scale * eps
        logp = actor.log_prob(obs, act)
    adv = -(eps**2).sum(-1)
    adv = (adv - adv.mean()) / adv.std()
    return TrainBatch(obs, act, logp, adv, torch.zeros(n), torch.zeros(n, dtype=torch.int64))


def _trpo(overrides: dict, obs_dim: int = 3, act_dim: int = 2):
    from paper_repro.algos.trpo import TRPO
    from paper_repro.envs import EnvSpec

    torch.manual_seed(0)
    cfg = make_config("trpo", {"hidden": "8", **overrides})
    return TRPO(cfg, EnvSpec(obs_dim, act_dim, -np.ones(act_dim), np.ones(act_dim), None))


def _cliff_batch(actor: GaussianActor, n: int = 400, seed: int = 4):
    """One state, 1-d actions from ``actor``; A = eps below 2 standard deviations and -10 beyond
    (a cliff), minus its component along eps^2 - 1 (no first-order pull on the std), then
    standardised. A short step of the mean to the right pays; a long one puts most of the
    importance weight on the cliff, and the surrogate falls below its old value."""
    from paper_repro.rollout import TrainBatch

    g = torch.Generator().manual_seed(seed)
    obs = torch.zeros(n, 1)
    with torch.no_grad():
        d = actor.distribution(obs)
        eps = torch.randn(n, 1, generator=g)
        act = d.loc + d.scale * eps
        logp = actor.log_prob(obs, act)
    e = eps[:, 0].double()
    adv = torch.where(e < 2.0, e, torch.full_like(e, -10.0))
    q = e**2 - 1
    adv = adv - (adv @ q) / (q @ q) * q
    adv = ((adv - adv.mean()) / adv.std()).float()
    return TrainBatch(obs, act, logp, adv, torch.zeros(n), torch.zeros(n, dtype=torch.int64))


def _record_line_search(algo) -> list[tuple[np.ndarray, np.ndarray]]:
    """The policies (means, stds on the batch states) the line search tries: its KL checks are
    the KL evaluations made without gradients (the Fisher products need them)."""
    tried = []
    mean_kl = algo._mean_kl

    def recording(batch, old):
        if not torch.is_grad_enabled():
            tried.append(_mean_and_std(algo.actor, batch.obs))
        return mean_kl(batch, old)

    algo._mean_kl = recording
    return tried


def _surrogate_gain(batch, m0, s0, m1, s1) -> float:
    """mean(pi_1 / pi_0 * A) - mean(A): the surrogate's change from the old policy (ratio 1)."""
    act, adv = batch.act.double().numpy(), batch.adv.double().numpy()
    ratio = np.exp(_gaussian_logp(act, m1, s1) - _gaussian_logp(act, m0, s0))
    return float(np.mean(ratio * adv) - np.mean(adv))


def test_trpo_step_on_a_hopper_batch_stays_in_the_trust_region_and_improves():
    from paper_repro.algos.trpo import TRPO

    cfg = make_config(
        "trpo", {"num_envs": 2, "steps_per_epoch": 600, "max_ep_len": 100, "hidden": "16"}
    )
    assert cfg.delta == 0.01
    algo, ro = _hopper_rollout(TRPO, cfg)
    batch = algo.prepare(ro)
    m0, s0 = _mean_and_std(algo.actor, batch.obs)
    stats = algo.update_policy(ro, batch)
    m1, s1 = _mean_and_std(algo.actor, batch.obs)
    kl = _gaussian_kl(m0, s0, m1, s1)
    assert 0 <= stats["backtrack"] < cfg.backtrack_iters  # a step accepted (-1: none was)
    assert 0.3 * cfg.delta < kl <= cfg.delta * (1 + 1e-5)  # a real step, inside the region
    # The surrogate mean(pi_new / pi_old * A) rose from its value at the old policy, mean(A).
    assert _surrogate_gain(batch, m0, s0, m1, s1) > 1e-3


def test_trpo_line_search_backs_off_to_the_trust_region():
    """Advantages that favour a narrower policy: the step shrinks the std, where the true KL
    grows much faster than its quadratic model, so the full step overshoots delta = 2 and the
    line search must back off; the step it accepts is inside the region."""
    algo = _trpo({"delta": 2.0})
    batch = _synthetic_batch(algo.actor)
    m0, s0 = _mean_and_std(algo.actor, batch.obs)
    stats = algo.update_policy(None, batch)
    m1, s1 = _mean_and_std(algo.actor, batch.obs)
    assert stats["backtrack"] >= 1  # the full step was rejected
    assert (s1 < s0).all()  # narrower, as the advantages ask
    assert 0.1 * 2.0 < _gaussian_kl(m0, s0, m1, s1) <= 2.0 * (1 + 1e-5)


def test_trpo_rejects_steps_that_lower_the_surrogate():
    """The cliff batch at delta = 8: every step refused (the full one and the next five here)
    was inside the trust region but lowered the surrogate; the one accepted raises it."""
    algo = _trpo({"delta": 8.0}, obs_dim=1, act_dim=1)
    batch = _cliff_batch(algo.actor)
    m0, s0 = _mean_and_std(algo.actor, batch.obs)
    tried = _record_line_search(algo)
    stats = algo.update_policy(None, batch)
    m1, s1 = _mean_and_std(algo.actor, batch.obs)
    assert stats["backtrack"] >= 1 and len(tried) == stats["backtrack"] + 1
    refused = tried[:-1]
    assert all(_gaussian_kl(m0, s0, *p) <= 8.0 for p in refused)
    assert all(_surrogate_gain(batch, m0, s0, *p) < 0 for p in refused)
    assert _gaussian_kl(m0, s0, m1, s1) <= 8.0 * (1 + 1e-5)
    assert _surrogate_gain(batch, m0, s0, m1, s1) > 0


@pytest.mark.parametrize(
    "overrides, dims, batch_of, why",
    [
        # The std-shrinking batch at delta = 1000: even the smallest step tried (0.8^9 of the
        # full one) shrinks the std so far that the true KL exceeds delta.
        ({"delta": 1000.0}, (3, 2), _synthetic_batch, "kl"),
        # The cliff batch with one candidate: the full step, inside KL 8, lowers the surrogate.
        ({"delta": 8.0, "backtrack_iters": 1}, (1, 1), _cliff_batch, "surrogate"),
    ],
)
def test_trpo_restores_the_old_policy_when_no_step_is_acceptable(overrides, dims, batch_of, why):
    algo = _trpo(overrides, *dims)
    batch = batch_of(algo.actor)
    before = {k: v.clone() for k, v in algo.actor.state_dict().items()}
    m0, s0 = _mean_and_std(algo.actor, batch.obs)
    tried = _record_line_search(algo)
    stats = algo.update_policy(None, batch)
    assert len(tried) == algo.cfg.backtrack_iters  # every candidate was tried and refused
    kls = [_gaussian_kl(m0, s0, *p) for p in tried]
    if why == "kl":
        assert min(kls) > algo.cfg.delta
    else:
        assert max(kls) <= algo.cfg.delta
        assert all(_surrogate_gain(batch, m0, s0, *p) < 0 for p in tried)
    assert stats["backtrack"] == -1 and stats["pi_iters"] == 0
    after = algo.actor.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert stats["kl"] == 0.0  # the old policy: log-probabilities exactly the batch's


def _ppo(overrides: dict, obs_dim: int = 3, act_dim: int = 2):
    from paper_repro.algos.ppo import PPO
    from paper_repro.envs import EnvSpec

    torch.manual_seed(0)
    cfg = make_config("ppo", {"hidden": "8", **overrides})
    return PPO(cfg, EnvSpec(obs_dim, act_dim, -np.ones(act_dim), np.ones(act_dim), None))


# (ratio, A, the sample's term of the clipped objective min(r A, clip(r, 0.8, 1.2) A), clipped?)
PPO_CLIP_CASES = [
    (1.5, 1.0, 1.2, True),  # min(1.5, 1.2): the gain is capped at 1 + eps
    (1.5, -1.0, -1.5, False),  # min(-1.5, -1.2): a loss is never capped
    (0.5, 1.0, 0.5, False),  # min(0.5, 0.8)
    (0.5, -1.0, -0.8, True),  # min(-0.5, -0.8): capped at 1 - eps
    (1.1, 2.0, 2.2, False),  # inside [0.8, 1.2]: r A
    (0.9, -3.0, -2.7, False),
    (1.25, 0.5, 0.6, True),  # min(0.625, 1.2 * 0.5)
    (0.7, -2.0, -1.6, True),  # min(-1.4, 0.8 * -2)
]


def _ratio_batch(actor: GaussianActor, ratios, advs):
    """One state-action pair per case, logp_old set so that pi / pi_old is the given ratio."""
    from paper_repro.rollout import TrainBatch

    n = len(ratios)
    obs = torch.linspace(-1, 1, n * 3).reshape(n, 3)
    act = torch.linspace(0.5, -0.5, n * 2).reshape(n, 2)
    with torch.no_grad():
        logp = actor.log_prob(obs, act)
    logp_old = logp - torch.log(torch.tensor(ratios, dtype=torch.float32))
    adv = torch.tensor(advs, dtype=torch.float32)
    return TrainBatch(obs, act, logp_old, adv, torch.zeros(n), torch.zeros(n, dtype=torch.int64))


def test_ppo_clipped_objective_by_hand():
    algo = _ppo({"clip_ratio": 0.2})
    params = list(algo.actor.parameters())
    for r, a, term, clipped in PPO_CLIP_CASES:
        batch = _ratio_batch(algo.actor, [r], [a])
        loss, loss_clip, kl = algo.policy_loss(batch, None)
        assert loss_clip.item() == pytest.approx(-term, rel=1e-6), (r, a)
        assert loss.item() == loss_clip.item()  # PPO adds nothing
        assert kl.item() == pytest.approx(-np.log(r), rel=1e-5)  # mean(logp_old - logp)
        grads = torch.autograd.grad(loss, params)
        if clipped:  # the clipped term is a constant: no gradient at all
            assert all(torch.count_nonzero(g) == 0 for g in grads), (r, a)
        else:  # -d(r A)/d theta = -r A grad log pi
            dlogp = torch.autograd.grad(algo.actor.log_prob(batch.obs, batch.act).sum(), params)
            for g, d in zip(grads, dlogp, strict=True):
                torch.testing.assert_close(g, -r * a * d, rtol=1e-5, atol=1e-7)
    # All eight together: the loss is minus the mean of the terms,
    # -(1.2 - 1.5 + 0.5 - 0.8 + 2.2 - 2.7 + 0.6 - 1.6) / 8 = 2.1 / 8 = 0.2625.
    ratios, advs, _, _ = zip(*PPO_CLIP_CASES, strict=True)
    _, loss_clip, _ = algo.policy_loss(_ratio_batch(algo.actor, ratios, advs), None)
    assert loss_clip.item() == pytest.approx(0.2625, rel=1e-6)
    # Another clip ratio moves the caps: eps = 0.6 leaves (1.5, +1) unclipped, term 1.5.
    wide = _ppo({"clip_ratio": 0.6})
    _, loss_clip, _ = wide.policy_loss(_ratio_batch(wide.actor, [1.5], [1.0]), None)
    assert loss_clip.item() == pytest.approx(-1.5, rel=1e-6)


def test_ppo_stops_its_policy_steps_once_the_kl_passes_1_5_target_kl():
    """A learning rate 7x the default on advantages that favour a narrower policy makes the KL grow
    fast. The loop checks the KL of the current policy before each step: every policy it
    stepped from was within 1.5 * target_kl (0.015), the one it stopped at is beyond."""
    algo = _ppo({"pi_lr": 0.002, "train_pi_iters": 20, "target_kl": 0.01})
    batch = _synthetic_batch(algo.actor)
    stepped_from = []
    step = algo.pi_optim.step

    def recording(*args, **kwargs):
        stepped_from.append(_mean_and_std(algo.actor, batch.obs))
        return step(*args, **kwargs)

    algo.pi_optim.step = recording
    stats = algo.update_policy(None, batch)
    act = batch.act.double().numpy()
    logp_old = batch.logp_old.double().numpy()

    def approx_kl(mu, std):  # the sample estimate mean(log pi_old(a|s) - log pi(a|s))
        return float(np.mean(logp_old - _gaussian_logp(act, mu, std)))

    k = stats["pi_iters"]
    assert 2 <= k < 20 and len(stepped_from) == k  # 9 here
    kls = [approx_kl(*p) for p in stepped_from]
    assert max(kls) <= 0.015
    assert max(kls) > 0.01  # past target_kl itself: the stop is at 1.5 times it
    assert approx_kl(*_mean_and_std(algo.actor, batch.obs)) > 0.015
    # With a target KL that is never reached every one of the 20 steps is taken.
    loose = _ppo({"pi_lr": 0.002, "train_pi_iters": 20, "target_kl": 1e9})
    assert loose.update_policy(None, _synthetic_batch(loose.actor))["pi_iters"] == 20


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
    assert (cfg.alpha, cfg.delay, cfg.cvar_clip_ratio) == (0.9, 0.002, 0.027)
    # nu = 10, lam = 2: u = 0.002 * 2 / 0.1 * (10 - est) = 0.04 * (10 - est) where est < 10,
    # capped at 0.027 |V|. Rows: est, V, u by hand.
    cases = [
        (0.0, 100.0, 0.4),  # 0.04 * 10 = 0.4 < cap 2.7
        (5.0, -10.0, 0.2),  # 0.04 * 5 = 0.2 < cap 0.27 (|V|: a negative V caps alike)
        (-40.0, 1000.0, 2.0),  # 0.04 * 50 = 2.0 < cap 27
        (5.0, -5.0, 0.135),  # 0.2 > cap 0.027 * 5 = 0.135: the cap binds
        (2.0, 4.0, 0.108),  # 0.04 * 8 = 0.32 > cap 0.027 * 4 = 0.108
        (9.5, 0.0, 0.0),  # 0.02 > cap 0: V = 0 is never penalised
        (10.0, 100.0, 0.0),  # est = nu: no penalty
        (10.5, 100.0, 0.0),  # just above nu: no penalty (and no bonus of 0.04 * -0.5)
        (20.0, 1.0, 0.0),  # est > nu: no penalty
    ]
    est, val, hand = (np.array(c) for c in zip(*cases, strict=True))
    u = per_step_penalty(est, val, nu=10.0, lam=2.0, cfg=cfg)
    np.testing.assert_allclose(u, hand, rtol=1e-12, atol=0)
    # Any shape: the same numbers as a (3, 3) array.
    u2 = per_step_penalty(est.reshape(3, 3), val.reshape(3, 3), nu=10.0, lam=2.0, cfg=cfg)
    np.testing.assert_allclose(u2, hand.reshape(3, 3), rtol=1e-12, atol=0)
    # lambda is not projected to >= 0 (the authors' code): lam = -1 makes u a bonus,
    # 0.002 * -1 / 0.1 * 10 = -0.2, which the cap (an upper bound only) leaves alone.
    assert per_step_penalty(np.array([0.0]), np.array([100.0]), 10.0, -1.0, cfg)[0] == (
        pytest.approx(-0.2, rel=1e-12)
    )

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


def _authors_buffer_advantages(rollout, gae: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The authors' SpinningUp buffer with its bug, replayed step by step in time order (one
    env): each step stores its penalty; at every path end (terminal, time limit or the epoch's
    cut) the path's GAE advantages are written and then the *whole* penalty buffer is
    subtracted from the whole advantage buffer. Both buffers start with stale numbers from an
    earlier epoch, as theirs do (they are never cleared)."""
    stale = np.random.default_rng(7)
    adv_buf, pen_buf = stale.normal(size=gae.size), stale.normal(size=gae.size)
    start = 0
    for t in range(gae.size):
        pen_buf[t] = u[t]
        if rollout.end[0, t]:
            adv_buf[start : t + 1] = gae[start : t + 1]
            adv_buf -= pen_buf
            start = t + 1
    return adv_buf


def test_whole_buffer_bug_with_one_env_is_the_authors_buffer():
    """With num_envs = 1 (the bug cell of paper-hopper), each step's penalty is subtracted once
    per path end at or after it, exactly as replaying the authors' buffer gives."""
    from paper_repro.algos.cppo_code import CPPOCode
    from paper_repro.rollout import evaluate_values

    cfg = make_config(
        "cppo-code",
        {
            "env_id": "Hopper-v5",
            "num_envs": 1,
            "steps_per_epoch": 700,
            "max_ep_len": 80,
            "whole_buffer_bug": True,
            "nu_start": 1e4,
            "hidden": "16",
        },
    )
    algo, ro = _hopper_rollout(CPPOCode, cfg)
    evaluate_values(ro, algo.critic)
    n_ends = int(ro.end.sum())
    assert n_ends >= 8 and ro.end[0, -1]  # several paths, the last one cut by the epoch end
    est = ro.return_so_far + ro.val
    u = per_step_penalty(est, ro.val, algo.nu, algo.lam, cfg)[0]
    assert (u > 0).mean() > 0.9  # the penalty acts nearly everywhere, so the counts matter
    gae, _ = super(CPPOCode, algo).advantages(ro)
    got, _ = algo.advantages(ro)
    expected = _authors_buffer_advantages(ro, gae[0], u)
    np.testing.assert_allclose(got[0], expected, rtol=0, atol=1e-9)
    # The count itself: the path ends at or after each step.
    ends_after = np.cumsum(ro.end[0][::-1])[::-1]
    np.testing.assert_array_equal(whole_buffer_multiplicity(ro)[0], ends_after)
    assert ends_after[0] == n_ends and ends_after[-1] == 1


def test_whole_buffer_bug_end_to_end_multiplies_each_penalty(tmp_path, monkeypatch):
    """Two short cppo-code trainings of the same seed, with and without the bug, E = 2 copies.
    Epoch 0 collects the same rollout in both (same initial policy and env seeds), so there the
    bug's total penalty must be the fixed run's penalty u times the number of path ends at or
    after each step in the one long copy-major buffer (counted here from the end flags); after
    that update the two policies, and so the next rollouts, differ."""
    from paper_repro.algos.base import Algorithm
    from paper_repro.algos.cppo_code import CPPOCode

    records: dict[bool, list[dict]] = {False: [], True: []}
    real = CPPOCode.advantages

    def recording(self, rollout):
        adv, ret = real(self, rollout)
        gae, _ = Algorithm.advantages(self, rollout)  # the plain GAE, before any penalty
        records[self.cfg.whole_buffer_bug].append(
            {"obs": rollout.obs.copy(), "end": rollout.end.copy(), "adv": adv, "gae": gae}
        )
        return adv, ret

    monkeypatch.setattr(CPPOCode, "advantages", recording)
    common = {"steps_per_epoch": 400, "num_envs": 2, "max_ep_len": 60, "hidden": "16"}
    # nu_start 100: nearly every step's estimated return is below nu, so the penalty acts on
    # nearly every step of epoch 0 (lambda there: 0.5 + 1e-3 * (2500 - 100) = 2.9 > 0).
    common["nu_start"] = 100.0
    res = {}
    for bug in (False, True):
        res[bug] = train(
            "cppo-code",
            env_id="Hopper-v5",
            seed=0,
            total_steps=2 * 400,
            out=tmp_path / f"bug{bug}",
            overrides={**common, "whole_buffer_bug": bug},
            progress_bar=False,
        )
        assert len(res[bug].progress) == 2 and (tmp_path / f"bug{bug}" / "done.json").is_file()
        assert len(records[bug]) == 2
    fixed, bug = records[False][0], records[True][0]
    assert np.array_equal(fixed["obs"], bug["obs"]) and np.array_equal(fixed["end"], bug["end"])
    np.testing.assert_array_equal(fixed["gae"], bug["gae"])
    u = fixed["gae"] - fixed["adv"]  # the fixed run's per-step penalty
    u_bug = bug["gae"] - bug["adv"]  # the bug run's total penalty
    assert (u > 0).mean() > 0.9
    # Path ends at or after each step, in copy 0's steps then copy 1's (a reversed cumsum).
    ends = fixed["end"].reshape(-1)
    m = np.cumsum(ends[::-1])[::-1].reshape(fixed["end"].shape)
    assert m[0, 0] == ends.sum() >= 10 and m[-1, -1] == 1 and m[1, 0] < m[0, -1]
    scale = np.abs(fixed["gae"]).max()
    np.testing.assert_allclose(u_bug, m * u, rtol=1e-9, atol=1e-12 * scale)
    np.testing.assert_allclose(bug["adv"], fixed["adv"] - (m - 1) * u, rtol=0, atol=1e-9 * scale)
    # Epoch 0 is the same epoch in both runs; its update differs, and so does what follows.
    assert res[False].progress[0]["ret_mean"] == res[True].progress[0]["ret_mean"]
    assert not np.array_equal(records[False][1]["obs"], records[True][1]["obs"])
    finals = [
        load_policy(tmp_path / f"bug{b}" / "policy_final.safetensors")[0] for b in (False, True)
    ]
    assert finals[0].keys() == finals[1].keys()
    assert any(not torch.equal(finals[0][k], finals[1][k]) for k in finals[0] if k[:3] == "pi.")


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


# -- eta_rule = "quantile" ---------------------------------------------------------------------
def empirical_lagrangian_in_eta(eta: float, returns: np.ndarray, lam: float, alpha: float) -> float:
    """The eta-dependent part of the epoch's empirical Lagrangian (4), written out directly."""
    return lam * (np.mean(np.maximum(eta - returns, 0.0)) / (1 - alpha) - eta)


@pytest.mark.parametrize("seed", range(40))
def test_quantile_rule_minimises_the_empirical_lagrangian_over_eta(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    alpha = float(rng.choice([0.5, 0.8, 0.9, 0.95, rng.uniform(0.05, 0.99)]))
    returns = rng.normal(0, 100, size=n)
    if seed % 3 == 0:  # ties, including at the quantile
        returns = np.round(returns / 100) * 100
    lam = float(rng.uniform(0.01, 50))
    lag = cvar(alpha=alpha, eta_rule="quantile", lambda_init=lam, beta_fraction=1.0)
    lag.begin_epoch(returns)
    best = empirical_lagrangian_in_eta(lag.state.eta, returns, lam, alpha)
    # The function is convex and piecewise linear with kinks at the returns: its minimum over
    # the reals is attained at one of them; check those and points around them.
    candidates = np.concatenate([returns, returns + 1e-3, returns - 1e-3, rng.normal(0, 200, 50)])
    others = [empirical_lagrangian_in_eta(e, returns, lam, alpha) for e in candidates]
    assert best <= min(others) + 1e-9 * max(1.0, abs(best))


def test_quantile_rule_sets_eta_every_epoch_and_takes_no_eta_step():
    lag = cvar(alpha=0.9, eta_rule="quantile", eta_lr=1e6, lambda_init=2.0)
    first, second = np.arange(10.0), np.arange(10.0) + 100
    lag.begin_epoch(first)
    assert lag.state.eta == lower_tail_var(first, 0.9)
    lag.end_epoch(first)
    assert lag.state.eta == lower_tail_var(first, 0.9)  # no eta step, whatever eta_lr
    lag.begin_epoch(second)
    assert lag.state.eta == lower_tail_var(second, 0.9)
    grad = cvar(alpha=0.9, eta_lr=1.0, lambda_init=2.0)  # the default: Appendix A's step
    grad.begin_epoch(first)
    eta0 = grad.state.eta
    g = grad.grad_eta(first)
    grad.end_epoch(first)
    assert grad.state.eta == eta0 - 1.0 * g
    grad.begin_epoch(second)
    assert grad.state.eta == eta0 - 1.0 * g  # kept, not reset from the returns


def test_gradient_is_the_default_eta_rule_and_bad_rules_are_refused():
    assert make_config("cppo").eta_rule == "gradient"
    assert make_config("pg-cmdp").eta_rule == "gradient"
    with pytest.raises(ValueError, match="eta_rule must be 'gradient' or 'quantile'"):
        make_config("cppo", {"eta_rule": "median"})


# -- pg-cmdp-code --------------------------------------------------------------------------------
def test_pg_cmdp_code_shifted_baseline_advantages_by_hand():
    """One copy, a terminated path of 3 steps then a cut path of 2: GAE with the shifted
    baseline inside paths, the critic's bootstrap at the cut, value targets unchanged."""
    from paper_repro.algos.pg_cmdp_code import shifted_baseline
    from paper_repro.rollout import Rollout, gae_advantages, next_values

    cfg = make_config("pg-cmdp-code", {"gamma": 0.9, "gae_lambda": 0.5})
    assert (cfg.delay, cfg.nu_delay, cfg.beta) == (0.8, 0.8, 0.0)  # the authors' run settings
    rew = np.array([[1.0, 2.0, 3.0, 4.0, 5.0]])
    val = np.array([[10.0, 9.0, 8.0, 7.0, 6.0]])
    so_far = np.array([[0.0, 1.0, 3.0, 0.0, 4.0]])
    end = np.array([[False, False, True, False, True]])
    r = Rollout(
        obs=np.zeros((1, 5, 1)),
        act=np.zeros((1, 5, 1)),
        logp=np.zeros((1, 5)),
        rew=rew,
        end=end,
        terminated=np.array([[False, False, True, False, False]]),
        return_so_far=so_far,
        traj_id=np.array([[0, 0, 0, 1, 1]]),
        trajectories=[],
        boot_index=np.array([[0, 4]]),
        boot_obs=np.zeros((1, 1)),
        val=val,
        boot_val=np.array([20.0]),
    )
    nu, lam = 12.0, 0.05
    est = so_far + val  # 10, 10, 11, 7, 10: all below nu
    b = shifted_baseline(est, val, nu, lam, cfg)
    expected_b = val - 0.8 * 0.05 / 0.1 * (nu - est)
    np.testing.assert_allclose(b, expected_b)
    adv, ret = gae_advantages(rew, b, next_values(r, b), end, 0.9, 0.5)
    # By hand: path 1 terminates (next value 0 after step 2), path 2 is cut (bootstrap V = 20).
    d = [
        1 + 0.9 * b[0, 1] - b[0, 0],
        2 + 0.9 * b[0, 2] - b[0, 1],
        3 + 0.0 - b[0, 2],
        4 + 0.9 * b[0, 4] - b[0, 3],
        5 + 0.9 * 20.0 - b[0, 4],
    ]
    hand = [d[0] + 0.45 * d[1] + 0.45**2 * d[2], d[1] + 0.45 * d[2], d[2], d[3] + 0.45 * d[4], d[4]]
    np.testing.assert_allclose(adv[0], hand)
    _, plain_ret = gae_advantages(rew, val, next_values(r), end, 0.9, 0.5)
    np.testing.assert_array_equal(ret, plain_ret)


def test_pg_cmdp_code_multiplier_updates_by_hand():
    from paper_repro.algos.pg_cmdp_code import PGCMDPCode, end_of_epoch_multipliers
    from paper_repro.envs import EnvSpec

    cfg = make_config("pg-cmdp-code", {"nu_start": 5.0, "lambda_init": 0.05})
    algo = PGCMDPCode(cfg, EnvSpec(1, 1, np.array([-1.0]), np.array([1.0]), None))
    algo.begin_epoch(None)
    assert algo.nu == 5.0 + 1e-3 * 0.05
    assert algo.lam == 0.05 + 1e-3 * (0.0 - (5.0 + 1e-3 * 0.05))  # not clipped at the start
    # est below nu = 5 on 2 of 4 steps (mean of those: 2); mean of all: 6.
    est = np.array([[1.0, 3.0], [9.0, 11.0]])
    nu, lam = end_of_epoch_multipliers(5.0, 0.05, est, cfg)
    assert nu == pytest.approx(0.8 * 6.0 - 1e-3 * 0.05 * 0.5 / 0.1)
    assert lam == pytest.approx(0.05 + 1e-3 * 2.0 / 0.1)  # 0.07, inside [0.001, 0.1]
    assert end_of_epoch_multipliers(5.0, 0.099, est + 50, cfg)[1] == 0.099  # no bad step
    assert end_of_epoch_multipliers(200.0, 0.09, est * 10, cfg)[1] == 0.1  # clipped above
    assert end_of_epoch_multipliers(5.0, 0.05, est - 100, cfg)[1] == 0.001  # clipped below


def test_pg_cmdp_code_run_clips_lambda_and_logs_nu(tmp_path):
    res = train(
        "pg-cmdp-code",
        env_id="Hopper-v5",
        seed=0,
        total_steps=3 * 800,
        out=tmp_path,
        overrides={"steps_per_epoch": 800, "num_envs": 2, "max_ep_len": 200, "hidden": "16"},
        progress_bar=False,
    )
    lams = [r["lam"] for r in res.progress]
    assert lams[0] == pytest.approx(0.5 + 1e-3 * (0.0 - 1e-3 * 0.5))  # first start-of-epoch step
    # After the first epoch end, lambda is clipped into [0.001, 0.1] before the next start step.
    for lam, row in zip(lams[1:], res.progress[:-1], strict=True):
        assert -0.001 <= lam <= 0.1 + 1e-6, (lam, row)
    assert all(np.isfinite(r["nu"]) and r["eta"] is None for r in res.progress)  # nu, as nu
