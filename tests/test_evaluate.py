"""Robustness evaluation: mass scaling, observation noise and attacks, seeded batched episodes,
resumable CSVs, VFR statistics, the error cases and the CLI."""

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from tiny_runs import tiny_hopper_run

import toy_envs  # noqa: F401  (registers the toy tasks)
from paper_repro import evaluate as ev
from paper_repro.attacks import critic_attack, fgsm, mad_attack, policy_kl, uniform_noise
from paper_repro.cli import main as cli_main
from paper_repro.disturbances import authors_protocol, default_levels
from paper_repro.envs import make_env
from paper_repro.evaluate import (
    COLUMNS,
    RISK_COLUMNS,
    evaluate_runs,
    load_agent,
    mc_horizon,
    policy_risk_stats,
    returns_to_go,
)
from paper_repro.nets import Critic, GaussianActor
from paper_repro.perturb import (
    TORSO_MASS_TODAY,
    default_torso_mass,
    gaussian_noise,
    scale_body_mass,
    scale_for_torso_mass,
    torso_mass,
    total_mass,
)
from paper_repro.train import train

POINT = "toy_envs:PointTarget-v0"


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def hopper_run(tmp_path_factory):
    return tiny_hopper_run(tmp_path_factory, "ppo")


@pytest.fixture(scope="module")
def point_run(tmp_path_factory):
    """PPO on PointTarget (8 epochs, ~7 s): steers x to 0 well enough for attacks to matter."""
    out = tmp_path_factory.mktemp("point")
    train(
        "ppo",
        env_id=POINT,
        seed=0,
        total_steps=1500 * 8,
        out=out,
        overrides={"steps_per_epoch": 1500, "num_envs": 3, "max_ep_len": 30},
        progress_bar=False,
    )
    return str(out)


# -- masses -----------------------------------------------------------------------------------
def test_scale_body_mass_scales_everything_survives_reset_and_is_idempotent():
    env = make_env("Hopper-v5")
    model = env.unwrapped.model
    env.reset(seed=0)
    m0, i0, sub0 = model.body_mass.copy(), model.body_inertia.copy(), model.body_subtreemass.copy()
    t0, tot0 = torso_mass(env), total_mass(env)
    env.step(env.action_space.sample())
    qpos = env.unwrapped.data.qpos.copy()

    scale_body_mass(env, 1.7)
    assert np.array_equal(env.unwrapped.data.qpos, qpos)  # mj_setConst's qpos0 is undone
    for _ in range(2):  # the second call is a no-op (not 1.7^2), and reset keeps the change
        assert torso_mass(env) == pytest.approx(1.7 * t0, rel=1e-12)
        assert total_mass(env) == pytest.approx(1.7 * tot0, rel=1e-12)
        np.testing.assert_allclose(model.body_inertia[1:], 1.7 * i0[1:], rtol=1e-12)
        np.testing.assert_allclose(model.body_subtreemass, 1.7 * sub0, rtol=1e-12)  # mj_setConst
        env.reset(seed=1)
        assert torso_mass(env) == pytest.approx(1.7 * t0, rel=1e-12)
        scale_body_mass(env, 1.7)
    scale_body_mass(env, 0.5)
    assert torso_mass(env) == pytest.approx(0.5 * t0, rel=1e-12)
    scale_body_mass(env, 1.0)
    assert np.array_equal(model.body_mass, m0) and np.array_equal(model.body_subtreemass, sub0)
    env.close()


def test_authors_mass_mode_is_their_script_masses_only():
    """mass_mode "authors" (the disturbance mass-authors) is the authors' test_mass.py: every
    body mass set to default_mass[j] * m / default_mass[1], nothing else changed."""
    env = make_env("Hopper-v5")
    model = env.unwrapped.model
    env.reset(seed=0)
    compiled = {
        f: getattr(model, f).copy()
        for f in ("body_mass", "body_inertia", "body_subtreemass", "dof_M0", "dof_invweight0")
    }
    m = 5.0  # a torso mass of their grid, in their units; k relative to their default 3.53
    k = m / 3.53
    # Their formula in their model (torso 3.53) is body_mass[j] = default_mass[j] * k.
    expected = compiled["body_mass"] * k
    for first in ("authors", "uniform"):  # whatever was set before, the result is the same
        scale_body_mass(env, 2.3, first)
        scale_body_mass(env, k, "authors")
        np.testing.assert_allclose(model.body_mass, expected, rtol=1e-12)
        assert torso_mass(env) == pytest.approx(k * compiled["body_mass"][1], rel=1e-12)
        for f in ("body_inertia", "body_subtreemass", "dof_M0", "dof_invweight0"):
            assert np.array_equal(getattr(model, f), compiled[f]), (first, f)
    # The uniform mode at the same k changes inertia and the derived constants too.
    scale_body_mass(env, k, "uniform")
    assert not np.array_equal(model.body_inertia, compiled["body_inertia"])
    assert not np.array_equal(model.body_subtreemass, compiled["body_subtreemass"])
    scale_body_mass(env, 1.0, "authors")
    for f, v in compiled.items():
        assert np.array_equal(getattr(model, f), v), f
    with pytest.raises(ValueError, match="unknown mass mode"):
        scale_body_mass(env, 1.0, "inertia")
    env.close()


def test_the_two_mass_modes_are_two_disturbances_with_their_own_rows(hopper_run, tmp_path):
    out = tmp_path / "mass.csv"
    uni = evaluate_runs(
        [hopper_run], "mass", levels=[0.4, 1.0], episodes=2, out=out, progress=False
    )
    auth = evaluate_runs(
        [hopper_run], "mass-authors", levels=[0.4, 1.0], episodes=2, out=out, progress=False
    )
    both = pd.read_csv(out)
    assert len(both) == 4 and set(both["disturbance"]) == {"mass", "mass-authors"}
    # At k = 1 both are the undisturbed task; at k = 0.4 the inertia differs, so do the returns.
    assert uni["ret_mean"].iloc[1] == auth["ret_mean"].iloc[1]
    assert uni["ret_mean"].iloc[0] != auth["ret_mean"].iloc[0]
    assert uni["torso_mass"].tolist() == auth["torso_mass"].tolist()


def test_scale_body_mass_errors():
    env = make_env("Hopper-v5")
    for k in (0.0, -1.0, float("nan"), float("inf"), "heavy"):
        with pytest.raises(ValueError, match="positive"):
            scale_body_mass(env, k)
    env.close()
    point = gym.make(POINT)
    with pytest.raises(ValueError, match="not a MuJoCo environment"):
        scale_body_mass(point, 2.0)


def test_torso_mass_tables_and_mapping():
    for fam, m in TORSO_MASS_TODAY.items():
        env = make_env(f"{fam}-v5")
        assert torso_mass(env) == pytest.approx(m, abs=6e-4), fam
        env.close()
    assert default_torso_mass("Hopper-v5", "paper") == 3.53
    assert default_torso_mass("HalfCheetah-v5", "paper") == 6.36
    assert scale_for_torso_mass("Hopper-v5", 3.53, "paper") == pytest.approx(1.0)
    assert scale_for_torso_mass("Swimmer-v5", 2 * 35.605) == pytest.approx(2.0)
    with pytest.raises(ValueError):
        scale_for_torso_mass("Hopper-v5", -1.0)
    levels, episodes = authors_protocol("Walker2d-v5", "mass")
    assert episodes == 5 and len(levels) == 100
    # The authors' README: --mass_lower_bound 1.0 --mass_upper_bound 7.5 --mass_number 100.
    np.testing.assert_allclose(levels * 3.53, np.linspace(1.0, 7.5, 100))
    assert authors_protocol("Hopper-v5", "mass-authors")[0].tolist() == levels.tolist()
    noise, fgsm_eps = (
        authors_protocol("Hopper-v5", "noise")[0],
        authors_protocol("Hopper-v5", "fgsm")[0],
    )
    assert len(noise) == len(fgsm_eps) == 100  # their --epsilon_num 100
    assert (noise[0], noise[-1], fgsm_eps[-1]) == (0.0, pytest.approx(0.4), pytest.approx(0.2))
    k = default_levels("mass", "Hopper-v5")
    np.testing.assert_allclose(k * 3.53, np.linspace(1, 7, 13))
    assert default_levels("noise", "Hopper-v5").max() == pytest.approx(0.4)
    assert default_levels("fgsm", "Hopper-v5").max() == pytest.approx(0.2)


# -- attacks ----------------------------------------------------------------------------------
def _nets(obs_dim=11, act_dim=3, seed=0):
    torch.manual_seed(seed)
    return GaussianActor(obs_dim, act_dim, (64, 32), "tanh", -0.5), Critic(
        obs_dim, (64, 32), "tanh"
    )


@pytest.mark.parametrize("eps", [0.0, 1e-3, 0.05, 0.2, 1.0])
def test_attack_budgets(eps):
    actor, critic = _nets()
    gen = torch.Generator().manual_seed(1)
    obs = torch.randn((64, 11), generator=gen, dtype=torch.float64) * 2
    d = fgsm(actor, obs, eps) - obs
    np.testing.assert_allclose(d.norm(dim=-1).numpy(), eps, rtol=1e-9, atol=1e-12)
    for attacked in (
        critic_attack(critic, obs, eps),
        mad_attack(actor, obs, eps, generator=gen),
        uniform_noise(obs, eps, torch.rand(obs.shape, generator=gen) * 2 - 1),
    ):
        assert attacked.shape == obs.shape and attacked.dtype == obs.dtype
        assert float((attacked - obs).abs().max()) <= eps + 1e-6
    if eps == 0:
        assert torch.equal(critic_attack(critic, obs, 0.0), obs)
        assert torch.equal(mad_attack(actor, obs, 0.0, generator=gen), obs)


def test_fgsm_direction_lowers_action_norm():
    actor, _ = _nets()
    obs = torch.randn((64, 11), dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    before = actor.mu_net(obs.float()).norm(dim=-1)
    after = actor.mu_net(fgsm(actor, obs, 0.01).float()).norm(dim=-1)
    assert (after < before).float().mean() > 0.95


def test_critic_and_mad_beat_uniform_noise_on_a_batch_of_states(hopper_run):
    actor, critic, _ = load_agent(hopper_run)
    env = make_env("Hopper-v5")
    states = []
    for s in range(64):
        o, _ = env.reset(seed=s)
        for _ in range(s % 7):
            o, *_ = env.step(env.action_space.sample())
        states.append(o)
    env.close()
    obs = torch.as_tensor(np.array(states))
    eps = 0.05
    rand = uniform_noise(
        obs, eps, torch.rand(obs.shape, generator=torch.Generator().manual_seed(3)) * 2 - 1
    )
    v = critic(obs.float())
    v_crit, v_rand = critic(critic_attack(critic, obs, eps).float()), critic(rand.float())
    assert (v_crit < v).all() and (v_crit < v_rand).all()
    kl_mad = policy_kl(
        actor, obs, mad_attack(actor, obs, eps, generator=torch.Generator().manual_seed(4))
    )
    kl_rand = policy_kl(actor, obs, rand)
    assert (kl_mad > kl_rand).float().mean() > 0.95 and kl_mad.mean() > 3 * kl_rand.mean()


def test_attack_input_errors():
    actor, critic = _nets()
    with pytest.raises(ValueError, match="eps"):
        fgsm(actor, torch.zeros(2, 11), -0.1)
    with pytest.raises(ValueError, match="shape"):
        critic_attack(critic, torch.zeros(11), 0.1)
    with pytest.raises(ValueError, match="steps"):
        mad_attack(actor, torch.zeros(2, 11), 0.1, steps=0)


def test_gaussian_noise_is_seeded_and_zero_at_eps_0():
    obs = np.ones((3, 4))

    def rngs():
        return [np.random.default_rng(i) for i in range(3)]

    assert np.array_equal(gaussian_noise(obs, 0.0, rngs()), obs)
    a, b = gaussian_noise(obs, 0.3, rngs()), gaussian_noise(obs, 0.3, rngs())
    assert np.array_equal(a, b) and not np.array_equal(a, obs)


# -- evaluation -------------------------------------------------------------------------------
STATS = ["ret_mean", "ret_std", "ret_min", "ret_max", "ret_cvar", "len_mean"]


@pytest.mark.parametrize("deterministic", [False, True])
def test_unit_levels_reproduce_the_undisturbed_returns(hopper_run, deterministic):
    kw = dict(episodes=4, deterministic=deterministic, progress=False, seed=3)
    none = evaluate_runs([hopper_run], "none", **kw).iloc[0]
    assert none["ret_std"] > 0  # the episodes differ (the comparison can fail)
    for dist, levels in [
        ("mass", [0.6, 1.0]),  # k = 1 at index 1: seeds do not depend on the level index
        ("noise", [0.0]),
        ("fgsm", [0.0]),
        ("critic", [0.0]),
        ("mad", [0.0]),
        ("uniform", [0.0]),
    ]:
        df = evaluate_runs([hopper_run], dist, levels=levels, **kw)
        row = df[df.level == (1.0 if dist == "mass" else 0.0)].iloc[0]
        assert [row[c] for c in STATS] == [none[c] for c in STATS], dist
    other = evaluate_runs([hopper_run], "none", **{**kw, "seed": 4}).iloc[0]
    assert other["ret_mean"] != none["ret_mean"]


def test_rows_and_columns(hopper_run, tmp_path):
    out = tmp_path / "mass.csv"
    df = evaluate_runs([hopper_run], "mass", levels=[0.5, 2.0], episodes=3, out=out, progress=False)
    assert list(df.columns) == COLUMNS
    on_disk = pd.read_csv(out)
    assert list(on_disk.columns) == COLUMNS and len(on_disk) == 2
    np.testing.assert_allclose(on_disk.torso_mass, [0.5 * 3.6652, 2.0 * 3.6652], rtol=1e-4)
    assert (on_disk.algo == "ppo").all() and (on_disk.env_id == "Hopper-v5").all()
    assert (on_disk.episodes == 3).all() and (on_disk.ret_min <= on_disk.ret_cvar).all()
    assert (on_disk.ret_cvar <= on_disk.ret_mean).all()
    noise = evaluate_runs([hopper_run], "noise", levels=[0.1], episodes=2, out=out, progress=False)
    assert math.isnan(noise.torso_mass[0]) and len(pd.read_csv(out)) == 3


def test_resume_does_not_redo_finished_rows(hopper_run, tmp_path, monkeypatch):
    out = tmp_path / "noise.csv"
    evaluate_runs([hopper_run], "noise", levels=[0.0, 0.1], episodes=2, out=out, progress=False)
    first = out.read_text()
    calls = []
    real = ev.run_episodes

    def counting(*args, **kwargs):
        calls.append(args[4])
        return real(*args, **kwargs)

    monkeypatch.setattr(ev, "run_episodes", counting)
    evaluate_runs([hopper_run], "noise", levels=[0.0, 0.1], episodes=2, out=out, progress=False)
    assert calls == [] and out.read_text() == first
    df = evaluate_runs(
        [hopper_run], "noise", levels=[0.0, 0.1, 0.2], episodes=2, out=out, progress=False
    )
    assert calls == [0.2] and len(df) == 3
    assert out.read_text().startswith(first)  # old rows kept byte for byte, the new one appended
    evaluate_runs([hopper_run], "noise", levels=[0.1], episodes=3, out=out, progress=False)
    assert calls == [0.2, 0.1]  # another episode count is another row
    evaluate_runs([hopper_run], "noise", levels=[0.1], episodes=3, out=out, progress=False)
    evaluate_runs(
        [hopper_run], "noise", levels=[0.1], episodes=3, alpha=0.8, out=out, progress=False
    )
    assert calls == [0.2, 0.1, 0.1]  # ret_cvar depends on alpha: another alpha is another row
    assert len(pd.read_csv(out)) == 5


def test_evaluation_errors(hopper_run, point_run, tmp_path):
    with pytest.raises(ValueError, match="unknown disturbance"):
        evaluate_runs([hopper_run], "wind", progress=False)
    with pytest.raises(ValueError, match=">= 0"):
        evaluate_runs([hopper_run], "fgsm", levels=[-0.1], progress=False)
    with pytest.raises(ValueError, match="> 0"):
        evaluate_runs([hopper_run], "mass", levels=[0.0], progress=False)
    with pytest.raises(ValueError, match="not a run folder"):
        evaluate_runs([tmp_path / "nowhere"], "none", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a run folder"):
        evaluate_runs([tmp_path / "empty"], "none", progress=False)
    with pytest.raises(ValueError, match="MuJoCo"):
        evaluate_runs([point_run], "mass", levels=[1.0], progress=False)
    with pytest.raises(ValueError, match="episodes"):
        evaluate_runs([hopper_run], "none", episodes=0, progress=False)
    bad = tmp_path / "other.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="other columns"):
        evaluate_runs([hopper_run], "none", episodes=1, out=bad, progress=False)


def test_attacks_lower_the_return_more_than_uniform_noise(point_run):
    # PointTarget: the policy must steer x to 0 (returns about -1 for this policy, -27 random).
    # eps = 0.5 is a quarter of x's range [-2, 2]; 20 episodes with common random numbers.
    rets = {
        d: evaluate_runs([point_run], d, levels=[0.5], episodes=20, progress=False).ret_mean[0]
        for d in ("none", "uniform", "critic", "mad")
    }
    drop = {d: rets["none"] - rets[d] for d in rets}
    assert drop["critic"] > 2 * drop["uniform"] + 0.5, rets
    assert drop["mad"] > 1.3 * drop["uniform"] + 0.2, rets


def test_policy_risk_stats(point_run, tmp_path, monkeypatch):
    out = tmp_path / "risk.csv"
    seen = []
    real = ev.run_episodes
    monkeypatch.setattr(ev, "run_episodes", lambda *a, **k: seen.append(real(*a, **k)) or seen[-1])
    df = policy_risk_stats([point_run], episodes=6, seed=2, out=out, progress=False)
    assert list(df.columns) == RISK_COLUMNS and list(pd.read_csv(out).columns) == RISK_COLUMNS
    row = df.iloc[0]
    none = evaluate_runs([point_run], "none", episodes=6, seed=2, progress=False).iloc[0]
    assert row.ret_mean == none.ret_mean and row.ret_cvar == none.ret_cvar
    # The VFRs recomputed from the recorded episodes, at the run's gamma 0.99 and time limit 30:
    # PointTarget never terminates, so every episode is truncated at 30 steps and keeps
    # t <= 30 - 1 - H with H = min(ceil(1 / 0.01), 30 // 2) = 15, i.e. t = 0..14; G_t summed
    # term by term.
    (batch,) = seen[:1]
    assert list(batch.lengths) == [30] * 6 and not batch.terminated.any()
    g = [sum(0.99**k * r[t + k] for k in range(30 - t)) for r in batch.rew for t in range(15)]
    assert row.vfr_mc == pytest.approx(max(g) - min(g), rel=1e-12)
    _, critic, _ = load_agent(point_run)
    with torch.no_grad():
        v = critic(torch.as_tensor(np.concatenate(batch.obs), dtype=torch.float32)).numpy()
    assert v.shape == (180,) and row.vfr_critic == pytest.approx(float(v.max() - v.min()))


def test_returns_to_go_and_horizon():
    np.testing.assert_allclose(returns_to_go(np.array([1.0, 2.0, 3.0]), 0.5), [2.75, 3.5, 3.0])
    # H = min(ceil(1 / (1 - gamma)), max_ep_len // 2), by hand:
    assert mc_horizon(0.99, 1000) == 100  # 1 / 0.01 = 100
    assert mc_horizon(0.999, 1000) == 500  # 1000, capped at 1000 // 2
    assert mc_horizon(0.0, 1000) == 1
    assert mc_horizon(0.5, 6) == 2  # 1 / 0.5 = 2 < 3
    assert mc_horizon(0.75, 6) == 3  # 1 / 0.25 = 4, capped at 6 // 2 = 3
    assert mc_horizon(0.75, 1000) == 4
    assert mc_horizon(0.75, 7) == 3  # 7 // 2
    # 1 / (1 - gamma) is an integer in exact arithmetic here: its float rounding must not add 1.
    assert mc_horizon(0.9, 1000) == 10  # 1 / (1 - 0.9) is 10.000000000000002 in floats
    assert mc_horizon(0.8, 1000) == 5
    assert mc_horizon(0.95, 1000) == 20
    assert mc_horizon(0.97, 1000) == 34  # 33.33...
    assert mc_horizon(0.995, 1000) == 200
    assert mc_horizon(0.9999, 10**6) == 10_000  # 10000.0000000011 in floats
    # gamma = 1 - 1/n has horizon exactly n; 1 - 1/(n - 0.5) has 1/(1 - gamma) = n - 0.5, so n.
    assert [mc_horizon(1 - 1 / n, 10**6) for n in range(1, 3001)] == list(range(1, 3001))
    assert [mc_horizon(1 - 1 / (n - 0.5), 10**6) for n in range(2, 3001)] == list(range(2, 3001))


def _linear_critic() -> Critic:
    """V(s) = 2 s_0 - s_1 + 0.5 exactly (one linear layer, weights set by hand)."""
    critic = Critic(2, (), "tanh")
    with torch.no_grad():
        critic.v_net[0].weight.copy_(torch.tensor([[2.0, -1.0]]))
        critic.v_net[0].bias.copy_(torch.tensor([0.5]))
    return critic


# Three episodes whose returns-to-go G_t were chosen first; rewards r_t = G_t - gamma G_{t+1}.
#   A terminated, 3 steps, G = [3, 4, 4]
#   B truncated by the time limit (6 = max_ep_len steps), G = [5, 6, 1, -1, -3, 20]
#   C terminated, 1 step, G = [10]
# gamma 0.5:  A r = [3 - 2, 4 - 2, 4] = [1, 2, 4]
#             B r = [5 - 3, 6 - 0.5, 1 + 0.5, -1 + 1.5, -3 - 10, 20] = [2, 5.5, 1.5, 0.5, -13, 20]
# gamma 0.75: A r = [3 - 3, 4 - 3, 4] = [0, 1, 4]
#             B r = [5 - 4.5, 6 - 0.75, 1 + 0.75, -1 + 2.25, -3 - 15, 20]
#                 = [0.5, 5.25, 1.75, 1.25, -18, 20]
VFR_REWARDS = {
    0.5: ([1.0, 2.0, 4.0], [2.0, 5.5, 1.5, 0.5, -13.0, 20.0], [10.0]),
    0.75: ([0.0, 1.0, 4.0], [0.5, 5.25, 1.75, 1.25, -18.0, 20.0], [10.0]),
}
# States; V = 2 s_0 - s_1 + 0.5 at each:
#   A [0, 0] [1, 0] [0, 1]                          V = 0.5, 2.5, -0.5
#   B [1, 1] [2, 0] [0, 0] [0, 2] [1, -1] [3, -2]    V = 1.5, 4.5, 0.5, -1.5, 3.5, 8.5
#   C [-1, 0]                                       V = -1.5
VFR_STATES = (
    [[0, 0], [1, 0], [0, 1]],
    [[1, 1], [2, 0], [0, 0], [0, 2], [1, -1], [3, -2]],
    [[-1, 0]],
)


def _hand_batch(rewards, states, terminated) -> ev.EpisodeBatch:
    rew = [np.array(r, dtype=float) for r in rewards]
    return ev.EpisodeBatch(
        returns=np.array([r.sum() for r in rew]),
        lengths=np.array([len(r) for r in rew]),
        terminated=np.array(terminated),
        obs=[np.array(s, dtype=float) for s in states],
        rew=rew,
    )


@pytest.mark.parametrize(
    "gamma, expected_mc",
    [
        # H = min(2, 6 // 2) = 2: B keeps t <= 6 - 1 - 2 = 3, G = 5, 6, 1, -1 (drops -3 and 20).
        # Kept: A {3, 4, 4}, B {5, 6, 1, -1}, C {10}: 10 - (-1) = 11.
        # (H one too large: 10 - 1 = 9; one too small: 10 + 3 = 13; nothing dropped: 20 + 3 = 23;
        # terminated episodes cut too: 6 + 1 = 7.)
        (0.5, 11.0),
        # H = min(4, 6 // 2) = 3 (the cap binds): B keeps t <= 2, G = 5, 6, 1.
        # Kept: {3, 4, 4, 5, 6, 1, 10}: 10 - 1 = 9. (Uncapped H = 4 would give 10 - 3 = 7.)
        (0.75, 9.0),
    ],
)
def test_value_function_ranges_by_hand(gamma, expected_mc):
    batch = _hand_batch(VFR_REWARDS[gamma], VFR_STATES, [True, False, True])
    vfr_critic, vfr_mc = ev.value_function_ranges(batch, _linear_critic(), gamma, max_ep_len=6)
    # The critic's range is over every visited state, including B's last steps that the Monte
    # Carlo estimate drops: max 8.5 (B, t = 5), min -1.5 (B, t = 3 and C): 10.
    assert vfr_critic == 10.0
    assert vfr_mc == expected_mc


def test_value_function_ranges_without_a_trustworthy_step():
    critic = _linear_critic()
    # gamma 0.5, max_ep_len 6: H = 2. A truncated episode of 2 steps keeps none of them (t <= -1).
    short = _hand_batch([[1.0, 1.0]], [[[0, 0], [1, 0]]], [False])
    vfr_critic, vfr_mc = ev.value_function_ranges(short, critic, 0.5, max_ep_len=6)
    assert vfr_critic == 2.0  # V = 0.5, 2.5
    assert math.isnan(vfr_mc)
    # Truncated after H + 1 = 3 steps: exactly t = 0 is kept, a range of 0 (not NaN).
    one = _hand_batch([[1.0, 2.0, 4.0]], [[[0, 0], [1, 0], [0, 1]]], [False])
    assert ev.value_function_ranges(one, critic, 0.5, max_ep_len=6)[1] == 0.0
    # The same 2-step episode terminated: both steps count (G = 1.5, 1): 0.5.
    term = _hand_batch([[1.0, 1.0]], [[[0, 0], [1, 0]]], [True])
    assert ev.value_function_ranges(term, critic, 0.5, max_ep_len=6)[1] == 0.5


# -- command line -----------------------------------------------------------------------------
def test_cli_evaluate_and_risk(hopper_run, point_run, tmp_path, capsys):
    out = tmp_path / "cli.csv"
    args = [hopper_run, "--levels", "0.8", "1.0", "--episodes", "2", "--no-progress"]
    assert cli_main(["evaluate", *args, "--disturbance", "mass", "--out", str(out)]) == 0
    df = pd.read_csv(out)
    assert list(df.columns) == COLUMNS and list(df.level) == [0.8, 1.0]
    assert cli_main(["evaluate", *args, "--disturbance", "mad", "--out", str(out)]) == 0
    assert len(pd.read_csv(out)) == 4
    risk = tmp_path / "risk.csv"
    assert (
        cli_main(["risk", hopper_run, "--episodes", "2", "--out", str(risk), "--no-progress"]) == 0
    )
    assert list(pd.read_csv(risk).columns) == RISK_COLUMNS
    capsys.readouterr()

    def fails(argv, message):
        assert cli_main(argv) == 2
        assert message in capsys.readouterr().err

    fails(
        ["evaluate", hopper_run, "--disturbance", "wind", "--out", str(out)], "unknown disturbance"
    )
    fails(
        ["evaluate", hopper_run, "--disturbance", "noise", "--levels", "-0.1", "--out", str(out)],
        ">= 0",
    )
    fails(
        ["evaluate", str(tmp_path), "--disturbance", "none", "--out", str(out)], "not a run folder"
    )
    fails(["risk", str(tmp_path), "--out", str(risk)], "not a run folder")
    fails(
        ["evaluate", point_run, "--disturbance", "mass", "--levels", "1", "--out", str(out)],
        "MuJoCo",
    )


@pytest.mark.slow
def test_attacks_on_a_balancing_inverted_pendulum(tmp_path):
    # ~70 s: PPO at its defaults balances the pendulum after 60k steps. Measured here (10
    # deterministic episodes, eps 0.1 / 0.2): uniform 1000 / 801, MAD 601 / 103 (911 at 0.1 with a
    # differently trained policy: 0.1 is too close to the edge), FGSM 48 / 11, critic 1000. The critic attack
    # does *not* hurt this task: V is almost flat on the balancing states (reward 1 per step), and
    # pushing the observation towards lower V makes the policy correct harder. Only MAD and FGSM
    # are asserted.
    train(
        "ppo",
        env_id="InvertedPendulum-v5",
        seed=0,
        total_steps=4000 * 15,
        out=tmp_path,
        progress_bar=False,
    )
    kw = dict(levels=[0.2], episodes=10, deterministic=True, progress=False)
    rets = {d: evaluate_runs([tmp_path], d, **kw).ret_mean[0] for d in ("uniform", "mad", "fgsm")}
    assert rets["mad"] < 0.9 * rets["uniform"] and rets["fgsm"] < 0.5 * rets["uniform"], rets


def _floats_needing_17_digits(rng: np.random.Generator, n: int) -> list[float]:
    """Random floats whose shortest round-tripping repr has 17 significant digits."""
    out: list[float] = []
    while len(out) < n:
        x = float(rng.normal() * 10 ** rng.uniform(-3, 4))
        digits = repr(abs(x)).replace(".", "").lstrip("0").split("e")[0]
        if len(digits) == 17:
            out.append(x)
    return out


def test_resume_keeps_finished_rows_byte_for_byte_whatever_the_numbers(hopper_run, tmp_path):
    """A resumed evaluation CSV re-serialises its finished rows; with 17-digit floats in them
    (which pandas' default parser does not round-trip) they must still come back unchanged."""
    out = tmp_path / "noise.csv"
    evaluate_runs([hopper_run], "noise", levels=[0.0, 0.1], episodes=2, out=out, progress=False)
    df = pd.read_csv(out, float_precision="round_trip")
    rng = np.random.default_rng(7)
    for col in ("ret_mean", "ret_std", "ret_min", "ret_max", "ret_cvar", "len_mean"):
        df[col] = _floats_needing_17_digits(rng, len(df))
    df.to_csv(out, index=False)
    first = out.read_text()
    # The hazard is real for these numbers: the default parser changes some of them.
    assert pd.read_csv(out).to_csv(index=False) != first
    evaluate_runs(
        [hopper_run], "noise", levels=[0.0, 0.1, 0.2], episodes=2, out=out, progress=False
    )
    text = out.read_text()
    assert text.startswith(first) and len(text.splitlines()) == 4


def test_tables_hold_run_folders_relative_to_their_root(hopper_run, tmp_path, monkeypatch):
    root = Path(hopper_run).parent
    rows = evaluate_runs(
        [hopper_run], "none", episodes=2, out=tmp_path / "none.csv", progress=False, root=root
    )
    risk = policy_risk_stats([hopper_run], episodes=2, progress=False, root=root)
    expected = Path(hopper_run).name
    assert list(rows["run_dir"]) == [expected] and list(risk["run_dir"]) == [expected]
    assert str(tmp_path) not in (tmp_path / "none.csv").read_text()
    assert "/" not in (tmp_path / "none.csv").read_text().split("\n")[1].split(",")[0]
    # A table written with absolute paths by an older version resumes just as well.
    old = pd.read_csv(tmp_path / "none.csv", float_precision="round_trip")
    old["run_dir"] = str(Path(hopper_run).resolve())
    old.to_csv(tmp_path / "none.csv", index=False)
    calls = []
    real = ev.run_episodes
    monkeypatch.setattr(ev, "run_episodes", lambda *a, **k: calls.append(a) or real(*a, **k))
    again = evaluate_runs(
        [hopper_run], "none", episodes=2, out=tmp_path / "none.csv", progress=False, root=root
    )
    assert calls == [] and list(again["run_dir"]) == [expected]


def test_a_finished_row_comes_back_at_the_level_asked_for(hopper_run, tmp_path, monkeypatch):
    """Older versions could store a level 1 ulp off the grid (a lossy read of their cache); the
    row still counts as finished, and the returned table names the grid's own level."""
    out = tmp_path / "noise.csv"
    grid = [0.0, 0.15000000000000002]  # np.linspace(0, 0.4, 9)[3]
    evaluate_runs([hopper_run], "noise", levels=grid, episodes=2, out=out, progress=False)
    df = pd.read_csv(out, float_precision="round_trip")
    df.loc[1, "level"] = np.nextafter(grid[1], 0.0)  # 0.15
    df.to_csv(out, index=False)
    monkeypatch.setattr(ev, "run_episodes", lambda *a, **k: pytest.fail("row redone"))
    again = evaluate_runs([hopper_run], "noise", levels=grid, episodes=2, out=out, progress=False)
    assert list(again["level"]) == grid


# -- the authors' CVaR penalty on a trained run ------------------------------------------------
@pytest.fixture(scope="module")
def cppo_code_run(tmp_path_factory):
    return tiny_hopper_run(tmp_path_factory, "cppo-code")


def test_penalty_activity_measures_the_authors_penalty(cppo_code_run):
    cfg = load_agent(cppo_code_run)[2]
    own = ev.penalty_activity(cppo_code_run, epochs=2, seed=3)
    assert own == ev.penalty_activity(cppo_code_run, epochs=2, seed=3)  # seeded
    assert own["steps"] == 2 * 1000 and 0.0 <= own["penalised"] <= 1.0
    assert own["advantage_std"] > 0
    # nu below every estimate: nothing is penalised.
    off = ev.penalty_activity(cppo_code_run, seed=3, multipliers=(-1e9, 1.0))
    assert off["penalised"] == 0.0 and math.isnan(off["penalty_mean"])
    assert math.isnan(off["capped"]) and math.isnan(off["return_so_far_median"])
    # nu far above every estimate and lambda tiny: every step is penalised, by
    # delay * lam / (1 - alpha) * (nu - est_t), far under the cap, and est_t is nothing beside nu.
    nu, lam = 1e9, 1e-14
    tiny = ev.penalty_activity(cppo_code_run, seed=3, multipliers=(nu, lam))
    assert tiny["penalised"] == 1.0 and tiny["capped"] == 0.0
    expected = cfg.delay * lam / (1.0 - cfg.alpha) * nu
    assert tiny["penalty_mean"] == pytest.approx(expected, rel=1e-5)
    # A large lambda: every penalised step is held at the cap.
    big = ev.penalty_activity(cppo_code_run, seed=3, multipliers=(nu, 1e9))
    assert big["penalised"] == 1.0 and big["capped"] == 1.0
    assert big["advantage_std"] == tiny["advantage_std"]  # the same epoch, before the penalty


def test_penalty_activity_refuses_runs_without_the_penalty(hopper_run, cppo_code_run):
    with pytest.raises(ValueError, match="a ppo run has no per-step CVaR penalty.*cppo-code"):
        ev.penalty_activity(hopper_run)
    with pytest.raises(ValueError, match="epochs must be a positive integer"):
        ev.penalty_activity(cppo_code_run, epochs=0)
