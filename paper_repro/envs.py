"""Environments: construction with clear errors, their spec, and the Gymnasium batch.

This module is the base every environment user builds on (it imports no other module of the
package): :func:`make_env`, :class:`EnvSpec` / :func:`env_spec`, and :class:`EnvBatch`, E
Gymnasium copies stepped together. The fast MuJoCo backends and the choice between them and
:class:`EnvBatch` live in :mod:`paper_repro.fastenv` (``make_env_batch``).

The paper used MuJoCo ``-v3`` tasks (mujoco-py); they cannot be installed with current
Gymnasium, so the defaults are the ``-v5`` tasks (see README, "Deviations").
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

PAPER_ENVS = ("Ant-v5", "HalfCheetah-v5", "Walker2d-v5", "Swimmer-v5", "Hopper-v5")


OLD_MUJOCO = re.compile(
    r"(Ant|HalfCheetah|Hopper|Humanoid|HumanoidStandup|Reacher|Swimmer|Walker2d)-v[0-3]"
)


def check_runnable(env_id: str) -> None:
    """ValueError for the MuJoCo ids Gymnasium 1.x still lists but cannot run (-v3 and older
    need mujoco-py; gymnasium's own error is an ImportError with terminal colour codes)."""
    old = OLD_MUJOCO.fullmatch(env_id)
    if old:
        raise ValueError(
            f"environment {env_id!r} needs mujoco-py and the old MuJoCo binaries, which "
            f"Gymnasium 1.x no longer runs; use {old.group(1)}-v5 (the paper's -v3 tasks as "
            "today's MuJoCo runs them; docs/method.md, Deviations)"
        )


def make_env(env_id: str, max_episode_steps: int | None = None, **kwargs: Any) -> gym.Env:
    """``gymnasium.make`` with errors that say what is wrong and what is allowed.

    Accepts every id ``gymnasium.make`` accepts, including ``"module:EnvName-vN"``. Observation and
    action spaces must both be ``Box`` (continuous control).
    """
    check_runnable(env_id)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # a version note, said above
            env = gym.make(env_id, max_episode_steps=max_episode_steps, **kwargs)
    except gym.error.Error as err:
        raise ValueError(_unknown_env(env_id, str(err))) from err
    except ModuleNotFoundError as err:
        hint = (
            "; run from the folder that holds it, or put that folder on PYTHONPATH"
            if ":" in env_id
            else ""
        )
        raise ValueError(f"environment {env_id!r}: cannot import its module ({err}){hint}") from err
    for what, space in (("observation", env.observation_space), ("action", env.action_space)):
        if not isinstance(space, gym.spaces.Box):
            env.close()
            raise ValueError(
                f"environment {env_id!r} has a {type(space).__name__} {what} space; this package"
                " needs Box observation and action spaces (continuous control)"
            )
    return env


def registered_spec(env_id: str) -> gym.envs.registration.EnvSpec:
    """The Gymnasium registry entry of ``env_id``.

    Accepts ``"module:EnvName-vN"`` (the module is imported first, as ``gymnasium.make`` does).
    Raises ValueError, saying what is allowed, if the module does not import or the id is not
    registered.
    """
    import importlib

    check_runnable(env_id)
    name = env_id
    if ":" in env_id:
        module, name = env_id.split(":", 1)
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise ValueError(
                _unknown_env(env_id, f"cannot import module {module!r}: {err}")
            ) from None
        if name not in gym.registry:
            raise ValueError(_unknown_env(env_id, f"module {module!r} registers no {name!r}"))
    spec = gym.registry.get(name)
    if spec is None:
        raise ValueError(_unknown_env(env_id, "not registered with Gymnasium"))
    return spec


def registered_time_limit(env_id: str) -> int | None:
    """The time limit ``env_id`` is registered with (``max_episode_steps``; None: it has none);
    ValueError as :func:`registered_spec`."""
    return registered_spec(env_id).max_episode_steps


def _unknown_env(env_id: str, why: str) -> str:
    return (
        f"unknown or unavailable environment {env_id!r} ({why}). The paper's tasks are "
        f"{', '.join(PAPER_ENVS)}; any registered Gymnasium id, or 'module:EnvName-vN', also works."
    )


@dataclass
class EnvSpec:
    """What the networks need to know about an environment."""

    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    max_episode_steps: int | None


def env_spec(env: gym.Env) -> EnvSpec:
    obs_space, act_space = env.observation_space, env.action_space
    return EnvSpec(
        obs_dim=int(np.prod(obs_space.shape)),
        act_dim=int(np.prod(act_space.shape)),
        act_low=np.asarray(act_space.low, dtype=np.float64).reshape(-1),
        act_high=np.asarray(act_space.high, dtype=np.float64).reshape(-1),
        max_episode_steps=env.spec.max_episode_steps if env.spec is not None else None,
    )


class EnvBatch:
    """E independent copies of one environment, stepped in lock-step.

    Unlike Gymnasium's vector envs it does not auto-reset: the caller sees the final observation of
    every episode (needed to bootstrap V on time-outs) and decides when to reset.
    The random state of each copy can be saved and restored, so a resumed run is exact.
    """

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        seed: int,
        max_episode_steps: int | None = None,
        copy_seeds: list[int] | None = None,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1; got {num_envs}")
        if copy_seeds is not None and len(copy_seeds) != num_envs:
            raise ValueError(f"copy_seeds has {len(copy_seeds)} entries for {num_envs} copies")
        self._copy_seeds = (
            [seed * 1000 + i for i in range(num_envs)]
            if copy_seeds is None
            else [int(s) for s in copy_seeds]
        )
        self.env_id = env_id
        self.envs = [make_env(env_id, max_episode_steps=max_episode_steps) for _ in range(num_envs)]
        self.spec = env_spec(self.envs[0])
        self.num_envs = num_envs
        self._seed = seed
        self._seeded = False

    def reset_all(self) -> np.ndarray:
        """Reset every copy; the first call seeds copy i with ``seed * 1000 + i`` (or its entry of
        ``copy_seeds``). Shape (E, obs)."""
        obs = []
        for i, env in enumerate(self.envs):
            seed = self._copy_seeds[i] if not self._seeded else None
            o, _ = env.reset(seed=seed)
            obs.append(o)
        self._seeded = True
        return np.stack(obs).astype(np.float64).reshape(self.num_envs, -1)

    def reset_one(self, i: int) -> np.ndarray:
        o, _ = self.envs[i].reset()
        return np.asarray(o, dtype=np.float64).reshape(-1)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy. Returns next_obs (E, obs), reward (E,), terminated (E,), truncated (E,)."""
        next_obs = np.empty((self.num_envs, self.spec.obs_dim))
        rew = np.empty(self.num_envs)
        term = np.zeros(self.num_envs, dtype=bool)
        trunc = np.zeros(self.num_envs, dtype=bool)
        low, high = self.spec.act_low, self.spec.act_high
        for i, env in enumerate(self.envs):
            # The Gaussian policy is unbounded; the simulator gets the action clipped to its box.
            a = np.clip(actions[i], low, high).astype(env.action_space.dtype)
            o, r, te, tr, _ = env.step(a)
            next_obs[i] = np.asarray(o).reshape(-1)
            rew[i], term[i], trunc[i] = r, te, tr
        return next_obs, rew, term, trunc

    def rng_states(self) -> list[dict]:
        """JSON-serialisable random states of all copies (for exact resume)."""
        return [env.unwrapped.np_random.bit_generator.state for env in self.envs]

    def set_rng_states(self, states: list[dict]) -> None:
        if len(states) != self.num_envs:
            raise ValueError(
                f"checkpoint has {len(states)} env states, this batch has {self.num_envs}"
            )
        for env, st in zip(self.envs, states, strict=True):
            env.unwrapped.np_random.bit_generator.state = st
        self._seeded = True

    def close(self) -> None:
        for env in self.envs:
            env.close()
