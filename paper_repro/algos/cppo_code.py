"""CPPO as the authors' public code does it (docs/sources.md), not as the paper writes it.

Instead of a trajectory-level term, a per-step penalty is subtracted from the GAE advantages:

    est_t = (undiscounted return of the path before r_t) + V(s_t)
    start of epoch:  lam <- lam + lambda_lr * (beta - nu)            (no projection to >= 0)
    u_t = delay * lam / (1 - alpha) * (nu - est_t)   if est_t < nu, else 0
    u_t <- min(u_t, |V(s_t)| * cvar_clip_ratio)
    A_t <- A_t - u_t, then the usual normalisation and the unchanged PPO-clip loss
    end of epoch:    nu <- nu_delay * mean_t est_t

``whole_buffer_bug=True`` reproduces that code's bug: at every path end the whole penalty buffer
(all earlier paths of the epoch, too) is subtracted again, so a step of path p is penalised once for
every path ending at or after p. Our E copies are treated as one buffer in copy-major order.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from paper_repro.algos.configs import CPPOCodeConfig
from paper_repro.algos.ppo import PPO
from paper_repro.envs import EnvBatch, EnvSpec
from paper_repro.rollout import (
    Rollout,
    TrainBatch,
    collect_rollout,
    estimated_returns,
    evaluate_values,
)


def per_step_penalty(
    est: np.ndarray, values: np.ndarray, nu: float, lam: float, cfg: CPPOCodeConfig
) -> np.ndarray:
    """u_t of the authors' code, any shape."""
    u = np.where(est < nu, cfg.delay * lam / (1.0 - cfg.alpha) * (nu - est), 0.0)
    return np.minimum(u, np.abs(values) * cfg.cvar_clip_ratio)


def whole_buffer_multiplicity(rollout: Rollout) -> np.ndarray:
    """How often the buggy code subtracts each step's penalty: #paths ending at or after its own."""
    n_paths = len(rollout.trajectories)
    # traj ids follow end order within a copy; rank them in copy-major order (one long buffer).
    order = sorted(
        range(n_paths), key=lambda i: (rollout.trajectories[i].env, rollout.trajectories[i].end)
    )
    rank = np.empty(n_paths, dtype=np.int64)
    rank[order] = np.arange(n_paths)
    return (n_paths - rank)[rollout.traj_id]


class CPPOCode(PPO):
    cfg: CPPOCodeConfig

    def __init__(self, cfg: CPPOCodeConfig, spec: EnvSpec):
        super().__init__(cfg, spec)
        self.nu = float(cfg.nu_start)
        self.lam = float(cfg.lambda_init)

    def advantages(self, rollout: Rollout) -> tuple[np.ndarray, np.ndarray]:
        adv, ret = super().advantages(rollout)
        est = estimated_returns(rollout)
        u = per_step_penalty(est, rollout.val, self.nu, self.lam, self.cfg)
        if self.cfg.whole_buffer_bug:
            u = u * whole_buffer_multiplicity(rollout)
        self._est_mean = float(est.mean())
        self._penalised = float((u != 0).mean())
        return adv - u, ret

    def begin_epoch(self, rollout: Rollout) -> None:
        self.lam += self.cfg.lambda_lr * (
            self.cfg.beta - self.nu
        )  # start of epoch, before the penalty

    def update_policy(self, rollout: Rollout, batch: TrainBatch) -> dict[str, float]:
        nu_used, lam_used = self.nu, self.lam
        stats = super().update_policy(rollout, batch)
        self.nu = self.cfg.nu_delay * self._est_mean
        stats.update(nu=nu_used, lam=lam_used, beta=self.cfg.beta, penalised_frac=self._penalised)
        return stats

    def extra_state(self) -> dict[str, Any]:
        return {"nu": self.nu, "lam": self.lam}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.nu, self.lam = float(state["nu"]), float(state["lam"])


def penalty_statistics(
    algo: CPPOCode, envs: EnvBatch, rng: np.random.Generator, epochs: int, nu: float, lam: float
) -> dict[str, float]:
    """How the penalty acts on ``algo``'s current actor and critic: ``epochs`` fresh epochs
    (``algo.cfg.steps_per_env`` steps in each of ``envs``' copies, actions sampled with ``rng``
    as in training), penalised with the multipliers ``nu`` and ``lam``.

    ``penalised``: share of steps with u_t > 0; ``capped``: share of those whose u_t is the cap
    ``cvar_clip_ratio * |V(s_t)|``; ``penalty_mean``: mean u_t over penalised steps, times the
    whole-buffer multiplicity if the config has the bug (reward units); ``advantage_std``: std
    of the GAE advantages before the penalty and before normalisation (the same units);
    ``return_so_far_median``: median undiscounted return of the path before a penalised step
    (small: the first steps of paths). NaN where nothing is penalised.
    """
    cfg = algo.cfg
    pens, caps, sizes, advs, so_far = [], [], [], [], []
    for _ in range(epochs):
        rollout = collect_rollout(algo.actor, envs, cfg.steps_per_env, rng)
        evaluate_values(rollout, algo.critic)
        adv, _ = PPO.advantages(algo, rollout)  # GAE alone: the penalty is what is measured
        u = per_step_penalty(estimated_returns(rollout), rollout.val, nu, lam, cfg)
        pen = u > 0
        caps.append(pen & (u >= np.abs(rollout.val) * cfg.cvar_clip_ratio))
        if cfg.whole_buffer_bug:
            u = u * whole_buffer_multiplicity(rollout)
        pens.append(pen)
        sizes.append(u[pen])
        advs.append(adv.ravel())
        so_far.append(rollout.return_so_far[pen])
    pen, cap = np.concatenate([p.ravel() for p in pens]), np.concatenate([c.ravel() for c in caps])
    size, sofar = np.concatenate(sizes), np.concatenate(so_far)
    n_pen = int(pen.sum())
    return {
        "steps": int(pen.size),
        "penalised": n_pen / pen.size,
        "capped": float(cap.sum() / n_pen) if n_pen else math.nan,
        "penalty_mean": float(size.mean()) if n_pen else math.nan,
        "advantage_std": float(np.concatenate(advs).std()),
        "return_so_far_median": float(np.median(sofar)) if n_pen else math.nan,
    }
