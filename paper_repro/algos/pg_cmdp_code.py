"""PG-CMDP as the authors' public code runs it (docs/sources.md), the baseline of the paper's
Table 1 numbers, not the Lagrangian of Chow & Ghavamzadeh that ``pg-cmdp`` implements.

A VPG (one policy-gradient step per epoch) whose stored baseline is shifted on the steps whose
estimated return falls below nu (``est_t`` as in ``cppo-code``):

    est_t = (undiscounted return of the path before r_t) + V(s_t)
    start of epoch:  nu  <- nu + nu_lr * lam
                     lam <- lam + lambda_lr * (beta - nu)              (not clipped here)
    b_t = V(s_t) - delay * lam / (1 - alpha) * (nu - est_t)   if est_t < nu, else V(s_t)
    A_t = GAE(lambda) with b in place of V inside each path; path ends bootstrap with the
          critic's V (unshifted), and the value targets (rewards-to-go) are unchanged
    end of epoch:    nu  <- nu_delay * mean_t est_t - nu_lr * lam * (#bad / #steps) / (1 - alpha)
                     lam <- clip(lam + lambda_lr * mean_{bad t} est_t / (1 - alpha),
                                 lambda_min, lambda_max)
                     (bad: est_t < nu; the mean over bad steps is 0 if there are none)

Raising the baseline lowers the advantages: ``b_t < V(s_t)`` on bad steps (for lam > 0) raises
delta_t there and lowers delta_{t-1}. The end-of-epoch step only reads the rollout, so doing it
after the policy step (here) or before it (that code) gives the same numbers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from paper_repro.algos.configs import PGCMDPCodeConfig
from paper_repro.algos.vpg import VPG
from paper_repro.envs import EnvSpec
from paper_repro.rollout import Rollout, TrainBatch, estimated_returns, gae_advantages, next_values


def shifted_baseline(
    est: np.ndarray, values: np.ndarray, nu: float, lam: float, cfg: PGCMDPCodeConfig
) -> np.ndarray:
    """b_t of the authors' PG-CMDP, any shape."""
    shift = np.where(est < nu, cfg.delay * lam / (1.0 - cfg.alpha) * (nu - est), 0.0)
    return values - shift


def end_of_epoch_multipliers(
    nu: float, lam: float, est: np.ndarray, cfg: PGCMDPCodeConfig
) -> tuple[float, float]:
    """(nu, lam) after the epoch whose per-step estimates are ``est`` (any shape)."""
    a = cfg.alpha
    bad = est < nu
    bad_mean = float(est[bad].mean()) if bad.any() else 0.0
    new_nu = cfg.nu_delay * float(est.mean()) - cfg.nu_lr * lam * float(bad.mean()) / (1.0 - a)
    new_lam = lam + cfg.lambda_lr * bad_mean / (1.0 - a)
    return new_nu, float(np.clip(new_lam, cfg.lambda_min, cfg.lambda_max))


class PGCMDPCode(VPG):
    cfg: PGCMDPCodeConfig

    def __init__(self, cfg: PGCMDPCodeConfig, spec: EnvSpec):
        super().__init__(cfg, spec)
        self.nu = float(cfg.nu_start)
        self.lam = float(cfg.lambda_init)

    def begin_epoch(self, rollout: Rollout) -> None:
        self.nu += self.cfg.nu_lr * self.lam
        self.lam += self.cfg.lambda_lr * (self.cfg.beta - self.nu)

    def advantages(self, rollout: Rollout) -> tuple[np.ndarray, np.ndarray]:
        est = estimated_returns(rollout)
        base = shifted_baseline(est, rollout.val, self.nu, self.lam, self.cfg)
        adv, ret = gae_advantages(
            rollout.rew,
            base,
            next_values(rollout, base),
            rollout.end,
            self.cfg.gamma,
            self.cfg.gae_lambda,
        )
        self._est = est
        return adv, ret

    def update_policy(self, rollout: Rollout, batch: TrainBatch) -> dict[str, float]:
        nu_used, lam_used = self.nu, self.lam
        stats = super().update_policy(rollout, batch)
        penalised = float((self._est < self.nu).mean())
        self.nu, self.lam = end_of_epoch_multipliers(self.nu, self.lam, self._est, self.cfg)
        stats.update(nu=nu_used, lam=lam_used, beta=self.cfg.beta, penalised_frac=penalised)
        return stats

    def extra_state(self) -> dict[str, Any]:
        return {"nu": self.nu, "lam": self.lam}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.nu, self.lam = float(state["nu"]), float(state["lam"])
