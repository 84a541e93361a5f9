"""The threaded MuJoCo backend against Gymnasium's -v5 envs, step for step, and the pipelined
critic fit against the sequential one."""

import numpy as np
import pytest

from paper_repro.envs import EnvBatch
from paper_repro.fastenv import (
    LEAN_SUPPORTED,
    SUPPORTED,
    LeanMujocoBatch,
    ThreadedMujocoBatch,
    make_env_batch,
    make_fast_batch,
)
from paper_repro.runfolder import comparable_progress, read_progress
from paper_repro.train import train

# Observation tolerance over the horizon: HalfCheetah is chaotic (contacts), so differences at the
# solver-tolerance level (no warm start carried by mujoco.rollout) grow; the others stay ~1e-12.
# The lean backend (Ant) steps each copy as Gymnasium does: bit for bit.
TOLERANCE = {
    "Hopper-v5": 1e-9,
    "Walker2d-v5": 1e-9,
    "Swimmer-v5": 1e-9,
    "HalfCheetah-v5": 1e-4,
    "Ant-v5": 0.0,
}


@pytest.mark.parametrize("env_id", sorted(SUPPORTED) + list(LEAN_SUPPORTED))
def test_same_observations_rewards_terminations_as_gymnasium(env_id):
    e_n, horizon = 3, 150
    fast = make_fast_batch(env_id, e_n, seed=11, max_episode_steps=60)
    ref = EnvBatch(env_id, e_n, seed=11, max_episode_steps=60)
    obs_f, obs_r = fast.reset_all(), ref.reset_all()
    np.testing.assert_array_equal(obs_f, obs_r)  # same reset noise from the same seeds
    rng = np.random.default_rng(0)
    worst, ends = 0.0, 0
    for _ in range(horizon):
        act = rng.uniform(-1.5, 1.5, (e_n, fast.spec.act_dim))  # includes out-of-box actions
        of, rf, tf, trf = fast.step(act)
        og, rg, tg, trg = ref.step(act)
        np.testing.assert_array_equal(tf, tg)
        np.testing.assert_array_equal(trf, trg)
        np.testing.assert_allclose(rf, rg, rtol=0, atol=TOLERANCE[env_id] * 10)
        worst = max(worst, float(np.abs(of - og).max()))
        for i in np.flatnonzero(tg | trg):
            ends += 1
            np.testing.assert_array_equal(fast.reset_one(i), ref.reset_one(i))
    assert worst <= TOLERANCE[env_id], worst
    assert ends > 0  # resets were exercised (time limit 60 < horizon)
    fast.close()
    ref.close()


def test_one_step_transitions_agree_from_identical_states():
    # From the same state, one step agrees to near machine precision even for HalfCheetah.
    fast = ThreadedMujocoBatch("HalfCheetah-v5", 1, seed=0)
    ref = EnvBatch("HalfCheetah-v5", 1, seed=0)
    fast.reset_all()
    ref.reset_all()
    rng = np.random.default_rng(1)
    u = ref.envs[0].unwrapped
    for _ in range(100):
        act = rng.uniform(-1, 1, (1, 6))
        og, rg, _, _ = ref.step(act)
        # copy the reference state into the fast backend, then step both once more
        fast.state[0, fast._qpos], fast.state[0, fast._qvel] = u.data.qpos, u.data.qvel
        act2 = rng.uniform(-1, 1, (1, 6))
        of, rf, _, _ = fast.step(act2)
        og, rg, _, _ = ref.step(act2)
        np.testing.assert_allclose(of, og, atol=1e-8)
        np.testing.assert_allclose(rf, rg, atol=1e-8)


def test_lean_ant_terminates_as_gymnasium_when_the_torso_leaves_the_healthy_range():
    fast, ref = LeanMujocoBatch("Ant-v5", 2, seed=3), EnvBatch("Ant-v5", 2, seed=3)
    np.testing.assert_array_equal(fast.reset_all(), ref.reset_all())
    act = np.full((2, 8), 0.3)
    for _ in range(5):
        fast.step(act), ref.step(act)
    for d in (fast._datas[1], ref.envs[1].unwrapped.data):
        d.qpos[2] = 2.0  # above the healthy z range (0.2, 1.0), as if thrown up
    of, rf, tf, trf = fast.step(act)
    og, rg, tg, trg = ref.step(act)
    np.testing.assert_array_equal(tf, [False, True])
    np.testing.assert_array_equal(tg, tf)
    np.testing.assert_array_equal(of, og)
    np.testing.assert_array_equal(rf, rg)  # copy 1 also loses the healthy reward
    # the same random state, so a resumed run continues the same reset noise
    assert fast.rng_states() == ref.rng_states()
    np.testing.assert_array_equal(fast.reset_one(1), ref.reset_one(1))
    fast.close()
    ref.close()


def test_auto_backend_choice():
    b = make_env_batch("Hopper-v5", 2, 0, 100)
    assert isinstance(b, ThreadedMujocoBatch)
    b.close()
    b = make_env_batch("Ant-v5", 2, 0, 100)
    assert isinstance(b, LeanMujocoBatch)
    b.close()
    b = make_env_batch("Ant-v5", 2, 0, 100, backend="gymnasium")
    assert isinstance(b, EnvBatch)
    b.close()
    b = make_env_batch("InvertedPendulum-v5", 2, 0, 100)
    assert isinstance(b, EnvBatch)
    b.close()
    with pytest.raises(ValueError, match="threaded backend supports"):
        make_env_batch("InvertedPendulum-v5", 2, 0, 100, backend="threaded")


def test_pipelined_critic_fit_gives_the_same_run(tmp_path):
    ov = {"steps_per_epoch": 800, "num_envs": 2, "max_ep_len": 200, "hidden": "16"}
    for name, pipe in (("seq", False), ("pipe", True)):
        train(
            "ppo",
            env_id="Hopper-v5",
            seed=2,
            total_steps=800 * 4,
            out=tmp_path / name,
            overrides={**ov, "pipeline_value_fit": pipe},
            progress_bar=False,
        )
    a = comparable_progress(read_progress(tmp_path / "seq" / "progress.csv"))
    b = comparable_progress(read_progress(tmp_path / "pipe" / "progress.csv"))
    assert a == b
