"""CPPO as the authors' public code does it (docs/sources.md), not as the paper writes it.

Instead of a trajectory-level term, a per-step penalty is subtracted from the GAE advantages:

    est_t = (undiscounted return of the path before r_t) + V(s_t)
    start of epoch:  lam <- lam + lam_lr * (beta - nu)               (no projection to >= 0)
    u_t = delay * lam / (1 - alpha) * (nu - est_t)   if est_t < nu, else 0
    u_t <- min(u_t, |V(s_t)| * cvar_clip_ratio)
    A_t <- A_t - u_t, then the usual normalisation and the unchanged PPO-clip loss
    end of epoch:    nu <- nu_delay * mean_t est_t

``whole_buffer_bug=True`` reproduces that code's bug: at every path end the whole penalty buffer
(all earlier paths of the epoch, too) is subtracted again, so a step of path p is penalised once for
every path ending at or after p. Our E copies are treated as one buffer in copy-major order.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from paper_repro.algos.ppo import PPO
from paper_repro.config import CPPOCodeConfig
from paper_repro.envs import EnvSpec
from paper_repro.rollout import Rollout, TrainBatch, estimated_returns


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
    PER_STEP_PENALTY: ClassVar[bool] = True

    def __init__(self, cfg: CPPOCodeConfig, spec: EnvSpec):
        super().__init__(cfg, spec)
        self.nu = float(cfg.nu_start)
        self.lam = float(cfg.lam_start)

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
        self.lam += self.cfg.lam_lr * (
            self.cfg.beta - self.nu
        )  # start of epoch, before the penalty

    def update_policy(self, rollout: Rollout, batch: TrainBatch) -> dict[str, float]:
        nu_used, lam_used = self.nu, self.lam
        stats = super().update_policy(rollout, batch)
        self.nu = self.cfg.nu_delay * self._est_mean
        stats.update(eta=nu_used, lam=lam_used, beta=self.cfg.beta, penalised_frac=self._penalised)
        return stats

    def extra_state(self) -> dict[str, Any]:
        return {"nu": self.nu, "lam": self.lam}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.nu, self.lam = float(state["nu"]), float(state["lam"])
