"""A batched, threaded MuJoCo backend for the paper's locomotion tasks (training throughput).

``ThreadedMujocoBatch`` steps E copies of Hopper/Walker2d/HalfCheetah/Swimmer ``-v5`` with
``mujoco.rollout`` (C threads, no GIL), and computes observations, rewards and terminations for
all copies at once with numpy. Gymnasium stays the reference: every constant (frame skip, reward
weights, healthy ranges, reset noise) is read from a Gymnasium instance of the same env, resets
draw the same random numbers in the same order from the same seeds, and tests check the two
step for step (``tests/test_fastenv.py``). Observations agree to ~1e-9: MuJoCo's solver warm
start is not carried between steps by ``mujoco.rollout``, which changes results at the level of
the solver tolerance.

Other env ids (Ant, any custom env) use the Gymnasium path (:class:`paper_repro.envs.EnvBatch`).
"""

from __future__ import annotations

import mujoco
import numpy as np
from gymnasium.utils import seeding
from mujoco import rollout as mj_rollout

from paper_repro.envs import EnvSpec, env_spec, make_env

# env family -> how its observation, reward and termination are built from (qpos, qvel).
SUPPORTED = {
    "Hopper-v5": "hopper",
    "Walker2d-v5": "walker2d",
    "HalfCheetah-v5": "halfcheetah",
    "Swimmer-v5": "swimmer",
}


def supports(env_id: str) -> bool:
    return env_id in SUPPORTED


class ThreadedMujocoBatch:
    """E copies of one MuJoCo task stepped by ``mujoco.rollout`` threads; same API as EnvBatch."""

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        seed: int,
        max_episode_steps: int | None = None,
        nthread: int = 2,
    ):
        if env_id not in SUPPORTED:
            raise ValueError(f"the threaded backend supports {sorted(SUPPORTED)}; got {env_id!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1; got {num_envs}")
        self.env_id, self.kind, self.num_envs = env_id, SUPPORTED[env_id], num_envs
        self._ref = make_env(env_id, max_episode_steps=max_episode_steps)
        self.spec: EnvSpec = env_spec(self._ref)
        u = self._ref.unwrapped
        self.model: mujoco.MjModel = u.model
        self.frame_skip = int(u.frame_skip)
        self.dt = float(u.dt)
        self.init_qpos, self.init_qvel = u.init_qpos.copy(), u.init_qvel.copy()
        self.noise = float(u._reset_noise_scale)
        self.forward_w, self.ctrl_w = float(u._forward_reward_weight), float(u._ctrl_cost_weight)
        self.healthy_reward = float(getattr(u, "_healthy_reward", 0.0))
        self.terminate_unhealthy = bool(getattr(u, "_terminate_when_unhealthy", False))
        self.z_range = getattr(u, "_healthy_z_range", None)
        self.angle_range = getattr(u, "_healthy_angle_range", None)
        self.state_range = getattr(u, "_healthy_state_range", None)
        self.time_limit = (
            max_episode_steps
            if max_episode_steps is not None
            else (self._ref.spec.max_episode_steps if self._ref.spec else None)
        )
        nq, nv = self.model.nq, self.model.nv
        self._spec_bits = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.nstate = mujoco.mj_stateSize(self.model, self._spec_bits)
        # Offsets of qpos and qvel inside the full-physics state: [time, qpos, qvel, ...].
        self._qpos = slice(1, 1 + nq)
        self._qvel = slice(1 + nq, 1 + nq + nv)
        self._x = 1  # qpos[0], the forward position
        skip = 2 if self.kind == "swimmer" else 1
        self._obs_slice = slice(1 + skip, 1 + nq + nv)
        self._vel_in_obs = slice(nq - skip, nq - skip + nv)
        self._clip_vel = self.kind in ("hopper", "walker2d")
        self._state_checked = slice(1 + 2, 1 + nq + nv)
        self._has_health = self.kind in ("hopper", "walker2d")
        self._models = [self.model] * num_envs
        self.state = np.zeros((num_envs, self.nstate))
        self._out = np.zeros((num_envs, self.frame_skip, self.nstate))
        self._ctrl = np.zeros((num_envs, self.frame_skip, self.model.nu))
        self._datas = [mujoco.MjData(self.model) for _ in range(nthread)]
        self._scratch = mujoco.MjData(self.model)
        self._pool = mj_rollout.Rollout(nthread=nthread)
        self._pool.__enter__()
        self._rngs = [seeding.np_random(seed * 1000 + i)[0] for i in range(num_envs)]
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._seeded = False
        self._seed = seed

    # -- resets ------------------------------------------------------------------------------
    def _reset_state(self, i: int) -> None:
        """Gymnasium's MujocoEnv.reset: mj_resetData, reset_model's noise, set_state, mj_forward."""
        rng, nq, nv = self._rngs[i], self.model.nq, self.model.nv
        qpos = self.init_qpos + rng.uniform(low=-self.noise, high=self.noise, size=nq)
        if self.kind == "halfcheetah":
            qvel = self.init_qvel + self.noise * rng.standard_normal(nv)
        else:
            qvel = self.init_qvel + rng.uniform(low=-self.noise, high=self.noise, size=nv)
        d = self._scratch
        mujoco.mj_resetData(self.model, d)
        d.qpos[:], d.qvel[:] = qpos, qvel
        mujoco.mj_forward(self.model, d)
        mujoco.mj_getState(self.model, d, self.state[i], self._spec_bits)
        self._elapsed[i] = 0

    def reset_all(self) -> np.ndarray:
        if not self._seeded:
            self._rngs = [seeding.np_random(self._seed * 1000 + i)[0] for i in range(self.num_envs)]
            self._seeded = True
        for i in range(self.num_envs):
            self._reset_state(i)
        return self._observe(self.state)

    def reset_one(self, i: int) -> np.ndarray:
        self._reset_state(i)
        return self._observe(self.state[i : i + 1])[0]

    # -- stepping ------------------------------------------------------------------------------
    # The per-step Python work is kept to a few whole-batch numpy calls: at 4 copies, each extra
    # call costs about as much as 10% of a Hopper physics step.
    def _observe(self, state: np.ndarray) -> np.ndarray:
        # qpos[skip:] and qvel are contiguous in the full-physics state.
        obs = state[:, self._obs_slice].copy()
        if self._clip_vel:
            vel = obs[:, self._vel_in_obs]
            np.minimum(np.maximum(vel, -10.0, out=vel), 10.0, out=vel)
        return obs

    def _healthy(self, state: np.ndarray) -> np.ndarray:
        qpos = state[:, self._qpos]
        z, angle = qpos[:, 1], qpos[:, 2]
        ok = (self.z_range[0] < z) & (z < self.z_range[1])
        ok &= (self.angle_range[0] < angle) & (angle < self.angle_range[1])
        if self.state_range is not None:
            sv = state[:, self._state_checked]  # concat(qpos, qvel)[2:]
            ok &= ((self.state_range[0] < sv) & (sv < self.state_range[1])).all(axis=1)
        return ok

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy. Returns next_obs (E, obs), reward (E,), terminated (E,), truncated (E,)."""
        # Gymnasium receives float32 actions (the action space's dtype): use the same numbers.
        act = np.minimum(np.maximum(actions, self.spec.act_low), self.spec.act_high).astype(
            np.float32
        )
        self._ctrl[:] = act[:, None, :]
        x_before = self.state[:, self._x].copy()
        self._pool.rollout(
            self._models,
            self._datas,
            self.state,
            self._ctrl,
            nstep=self.frame_skip,
            state=self._out,
            skip_checks=True,
        )
        state = self.state
        state[:] = self._out[:, -1]
        x_vel = (state[:, self._x] - x_before) / self.dt
        ctrl_cost = self.ctrl_w * np.add.reduce(np.square(act), axis=1, dtype=np.float32)
        reward = self.forward_w * x_vel - ctrl_cost
        if self._has_health:
            healthy = self._healthy(state)
            reward += healthy * self.healthy_reward
            terminated = ~healthy if self.terminate_unhealthy else np.zeros_like(healthy)
        else:
            terminated = np.zeros(self.num_envs, dtype=bool)
        self._elapsed += 1
        if self.time_limit:
            truncated = (self._elapsed >= self.time_limit) & ~terminated
        else:
            truncated = np.zeros_like(terminated)
        return self._observe(state), reward, terminated, truncated

    # -- random state (exact resume) -----------------------------------------------------------
    def rng_states(self) -> list[dict]:
        return [r.bit_generator.state for r in self._rngs]

    def set_rng_states(self, states: list[dict]) -> None:
        if len(states) != self.num_envs:
            raise ValueError(
                f"checkpoint has {len(states)} env states, this batch has {self.num_envs}"
            )
        for r, st in zip(self._rngs, states, strict=True):
            r.bit_generator.state = st
        self._seeded = True

    def close(self) -> None:
        if self._pool is not None:
            self._pool.__exit__(None, None, None)
            self._pool = None
        self._ref.close()
