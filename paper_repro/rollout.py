"""The shared rollout and advantage core, written once and used by every algorithm.

One epoch = ``steps_per_env`` steps in each of E environment copies (E * steps_per_env steps in
all, the configured steps per epoch). As in SpinningUp, every copy is reset at the start of the
epoch, so each trajectory belongs to one policy; a trajectory still running when the epoch ends is
*cut* and bootstrapped with V, like one truncated by the time limit.

Trajectories and the CVaR statistics: D(xi) is the undiscounted return of a trajectory. Only
*complete* trajectories (terminated, or truncated by the time limit ``max_ep_len``) have a return
D(xi); cut trajectories are excluded from every CVaR statistic (their partial return would look
like a catastrophe). With steps_per_env >= max_ep_len every copy completes at least one.

Array shapes: (E, T) for per-step arrays, with E copies and T = steps_per_env; the flattened
training batch keeps each copy's steps contiguous (index e * T + t), as a single env would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from paper_repro.envs import EnvBatch
from paper_repro.nets import Critic, FrozenGaussianPolicy, GaussianActor


@dataclass
class Trajectory:
    """One path inside an epoch: steps ``start..end`` (inclusive) of copy ``env``."""

    env: int
    start: int
    end: int
    ret: float  # undiscounted return D(xi) of the steps inside this epoch
    complete: bool  # terminated or truncated by the time limit (False: cut by the epoch end)
    terminated: bool

    @property
    def length(self) -> int:
        return self.end - self.start + 1


@dataclass
class Rollout:
    """Everything one epoch of interaction produced. Per-step arrays have shape (E, T)."""

    obs: np.ndarray  # (E, T, obs_dim)
    act: np.ndarray  # (E, T, act_dim)
    logp: np.ndarray  # (E, T) log pi_old(a|s)
    rew: np.ndarray  # (E, T)
    end: np.ndarray  # (E, T) bool: the path ends after this step (terminated, truncated or cut)
    terminated: np.ndarray  # (E, T) bool: true terminal state, V(s') = 0
    return_so_far: np.ndarray  # (E, T) undiscounted return of the path before this step's reward
    traj_id: np.ndarray  # (E, T) int: index into ``trajectories``
    trajectories: list[Trajectory]
    boot_index: np.ndarray  # (K, 2) (e, t) of truncated or cut path ends, needing V(s_{t+1})
    boot_obs: np.ndarray  # (K, obs_dim) their final observations
    val: np.ndarray | None = None  # (E, T) V(s_t), filled by ``evaluate_values``
    boot_val: np.ndarray | None = None  # (K,) V of final observations

    @property
    def num_envs(self) -> int:
        return self.rew.shape[0]

    @property
    def steps(self) -> int:
        return self.rew.size

    def complete_returns(self) -> np.ndarray:
        """D(xi) of every complete trajectory of the epoch, in the order they ended per copy."""
        return np.array([tr.ret for tr in self.trajectories if tr.complete], dtype=np.float64)

    def complete_lengths(self) -> np.ndarray:
        return np.array([tr.length for tr in self.trajectories if tr.complete], dtype=np.int64)


def collect_rollout(
    actor: GaussianActor, envs: EnvBatch, steps_per_env: int, rng: np.random.Generator
) -> Rollout:
    """Run the current policy for ``steps_per_env`` steps in every copy (resetting them first).

    Actions are sampled with ``rng`` from a numpy copy of the actor (FrozenGaussianPolicy).
    """
    return collect_rollouts([actor], envs, steps_per_env, [rng])[0]


@dataclass
class _EpochBuffers:
    """The per-step arrays of one epoch of every copy, (n, T[, dim]) each."""

    obs: np.ndarray
    act: np.ndarray
    logp: np.ndarray
    rew: np.ndarray
    so_far: np.ndarray
    end: np.ndarray
    term: np.ndarray
    traj: np.ndarray

    @classmethod
    def empty(cls, n: int, steps: int, obs_dim: int, act_dim: int) -> _EpochBuffers:
        shape = (n, steps)
        return cls(
            obs=np.empty((*shape, obs_dim)),
            act=np.empty((*shape, act_dim)),
            logp=np.empty(shape),
            rew=np.empty(shape),
            so_far=np.empty(shape),
            end=np.zeros(shape, dtype=bool),
            term=np.zeros(shape, dtype=bool),
            traj=np.empty(shape, dtype=np.int64),
        )

    def rollout(
        self,
        rows: slice,
        trajectories: list[Trajectory],
        boot_index: list[tuple[int, int]],
        boot_obs: list[np.ndarray],
    ) -> Rollout:
        """The rollout of the copies ``rows`` (one run's), with its trajectories and the
        observations its cut trajectories bootstrap from."""
        return Rollout(
            obs=self.obs[rows],
            act=self.act[rows],
            logp=self.logp[rows],
            rew=self.rew[rows],
            end=self.end[rows],
            terminated=self.term[rows],
            return_so_far=self.so_far[rows],
            traj_id=self.traj[rows],
            trajectories=trajectories,
            boot_index=np.array(boot_index, dtype=np.int64).reshape(-1, 2),
            boot_obs=np.array(boot_obs).reshape(-1, self.obs.shape[-1]),
        )


def collect_rollouts(
    actors: list[GaussianActor],
    envs: EnvBatch,
    steps_per_env: int,
    rngs: list[np.random.Generator],
) -> list[Rollout]:
    """One epoch of K runs at once: run k's policy acts in copies ``k*E .. (k+1)*E - 1`` of
    ``envs`` (E = envs.num_envs / K), drawing its actions from ``rngs[k]``; one step of the batch
    steps every run's copies together. Returns K rollouts, each exactly what
    :func:`collect_rollout` gives that run alone (the same numbers: each run's actions, draws
    and copies are its own; elementwise numpy work does not depend on the other rows).
    """
    k_runs = len(actors)
    if k_runs < 1 or len(rngs) != k_runs or envs.num_envs % k_runs:
        raise ValueError(
            f"{k_runs} policies and {len(rngs)} generators for {envs.num_envs} copies: need one "
            "generator per policy and the same number of copies for each"
        )
    policies = [FrozenGaussianPolicy(a) for a in actors]
    per = envs.num_envs // k_runs
    n, obs_dim, act_dim = envs.num_envs, envs.spec.obs_dim, envs.spec.act_dim
    buf = _EpochBuffers.empty(n, steps_per_env, obs_dim, act_dim)
    trajectories: list[list[Trajectory]] = [[] for _ in range(k_runs)]
    boot_index: list[list[tuple[int, int]]] = [[] for _ in range(k_runs)]
    boot_obs: list[list[np.ndarray]] = [[] for _ in range(k_runs)]

    obs = envs.reset_all()
    ep_ret = np.zeros(n)
    ep_start = np.zeros(n, dtype=np.int64)
    act = np.empty((n, act_dim))
    logp = np.empty(n)

    for t in range(steps_per_env):
        for k, (policy, rng) in enumerate(zip(policies, rngs, strict=True)):
            rows = slice(k * per, (k + 1) * per)
            act[rows], logp[rows] = policy.act(obs[rows], rng)
        next_obs, rew, term, trunc = envs.step(act)
        buf.obs[:, t], buf.act[:, t], buf.logp[:, t], buf.rew[:, t] = obs, act, logp, rew
        buf.so_far[:, t] = ep_ret
        ep_ret += rew
        last = t == steps_per_env - 1
        for g in np.flatnonzero(term | trunc | last):
            k, i = divmod(int(g), per)
            terminated = bool(term[g])
            complete = terminated or bool(trunc[g])
            buf.end[g, t], buf.term[g, t] = True, terminated
            tid = len(trajectories[k])
            trajectories[k].append(
                Trajectory(i, int(ep_start[g]), t, float(ep_ret[g]), complete, terminated)
            )
            buf.traj[g, ep_start[g] : t + 1] = tid
            if not terminated:
                boot_index[k].append((i, t))
                boot_obs[k].append(next_obs[g].copy())
            if complete and not last:
                next_obs[g] = envs.reset_one(int(g))
            ep_ret[g], ep_start[g] = 0.0, t + 1
        obs = next_obs

    return [
        buf.rollout(slice(k * per, (k + 1) * per), trajectories[k], boot_index[k], boot_obs[k])
        for k in range(k_runs)
    ]


def evaluate_values(rollout: Rollout, critic: Critic) -> None:
    """Fill V(s_t) and V of bootstrap observations, in one batched forward pass each.

    In the sequential algorithm the critic fitted at the end of epoch k is first used on epoch
    k+1's samples and actions depend only on the policy, so evaluating after the rollout is exact.
    """
    e, t, d = rollout.obs.shape
    rollout.val = critic.values(rollout.obs.reshape(e * t, d)).reshape(e, t)
    rollout.boot_val = critic.values(rollout.boot_obs) if len(rollout.boot_obs) else np.zeros(0)


def next_values(rollout: Rollout, val: np.ndarray | None = None) -> np.ndarray:
    """V(s_{t+1}) per step, with the bootstrap at path ends: 0 if terminated, V(final obs) else.

    ``val`` (E, T) replaces ``rollout.val`` inside paths (a shifted baseline, as in the authors'
    PG-CMDP); the bootstrap values at path ends are the critic's either way.
    """
    assert rollout.val is not None and rollout.boot_val is not None, "call evaluate_values first"
    val = rollout.val if val is None else val
    nxt = np.zeros_like(val)
    nxt[:, :-1] = val[:, 1:]
    nxt[rollout.end] = 0.0
    if len(rollout.boot_index):
        nxt[rollout.boot_index[:, 0], rollout.boot_index[:, 1]] = rollout.boot_val
    return nxt


def gae_advantages(
    rew: np.ndarray,
    val: np.ndarray,
    next_val: np.ndarray,
    end: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(lambda) advantages and discounted rewards-to-go (the value targets).

    All arrays (E, T). ``next_val[e, t]`` is V(s_{t+1}) inside a path and the bootstrap value at a
    path end (0 for a terminal state). Returns (adv, ret), both (E, T):

        delta_t = r_t + gamma V(s_{t+1}) - V(s_t)
        A_t     = delta_t + gamma lam A_{t+1}          (A_{t+1} := 0 after a path end)
        R_t     = r_t + gamma R_{t+1}                  (R_{t+1} := bootstrap after a path end)
    """
    delta = rew + gamma * next_val - val
    adv = np.empty_like(rew)
    ret = np.empty_like(rew)
    adv_next = np.zeros(rew.shape[0])
    ret_next = np.zeros(rew.shape[0])
    for t in range(rew.shape[1] - 1, -1, -1):
        cont = ~end[:, t]
        adv_next = delta[:, t] + gamma * lam * np.where(cont, adv_next, 0.0)
        ret_next = rew[:, t] + gamma * np.where(cont, ret_next, next_val[:, t])
        adv[:, t], ret[:, t] = adv_next, ret_next
    return adv, ret


def estimated_returns(rollout: Rollout) -> np.ndarray:
    """The authors' per-step return estimate (E, T): the undiscounted return of the path before
    r_t plus V(s_t) (their CPPO and PG-CMDP code compare it with nu)."""
    assert rollout.val is not None, "call evaluate_values first"
    return rollout.return_so_far + rollout.val


@dataclass
class TrainBatch:
    """Flattened tensors for the updates (N = E * T samples)."""

    obs: torch.Tensor  # (N, obs_dim) float32
    act: torch.Tensor  # (N, act_dim)
    logp_old: torch.Tensor  # (N,)
    adv: torch.Tensor  # (N,) normalised to mean 0, std 1 (SpinningUp)
    ret: torch.Tensor  # (N,) value targets
    traj_id: torch.Tensor  # (N,) int64 index into the rollout's trajectories


def normalise(x: np.ndarray) -> np.ndarray:
    return (x - x.mean()) / (x.std() + 1e-8)


def make_train_batch(rollout: Rollout, adv: np.ndarray, ret: np.ndarray) -> TrainBatch:
    """Flatten (E, T) arrays copy-major and normalise the advantages."""
    n = rollout.steps
    f32 = torch.float32
    return TrainBatch(
        obs=torch.as_tensor(rollout.obs.reshape(n, -1), dtype=f32),
        act=torch.as_tensor(rollout.act.reshape(n, -1), dtype=f32),
        logp_old=torch.as_tensor(rollout.logp.reshape(n), dtype=f32),
        adv=torch.as_tensor(normalise(adv.reshape(n)), dtype=f32),
        ret=torch.as_tensor(ret.reshape(n), dtype=f32),
        traj_id=torch.as_tensor(rollout.traj_id.reshape(n), dtype=torch.int64),
    )
