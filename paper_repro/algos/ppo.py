"""PPO-clip as in SpinningUp: up to train_pi_iters full-batch Adam steps with KL early stopping."""

from __future__ import annotations

import numpy as np
import torch

from paper_repro.algos.base import Algorithm
from paper_repro.algos.configs import PPOConfig
from paper_repro.envs import EnvSpec
from paper_repro.rollout import Rollout, TrainBatch


class PPO(Algorithm):
    cfg: PPOConfig

    def __init__(self, cfg: PPOConfig, spec: EnvSpec):
        super().__init__(cfg, spec)
        self.pi_optim = torch.optim.Adam(self.actor.parameters(), lr=cfg.pi_lr)
        self.optimizers["pi"] = self.pi_optim

    def extra_policy_loss(self, logp: torch.Tensor, rollout: Rollout) -> torch.Tensor | float:
        """Hook for terms added to the clipped objective (CPPO's CVaR penalty)."""
        return 0.0

    def policy_loss(
        self, batch: TrainBatch, rollout: Rollout
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        logp = self.actor.log_prob(batch.obs, batch.act)
        ratio = torch.exp(logp - batch.logp_old)
        eps = self.cfg.clip_ratio
        clipped = torch.clamp(ratio, 1 - eps, 1 + eps) * batch.adv
        loss_clip = -torch.min(ratio * batch.adv, clipped).mean()
        approx_kl = (batch.logp_old - logp).mean()
        return loss_clip + self.extra_policy_loss(logp, rollout), loss_clip, approx_kl

    def update_policy(self, rollout: Rollout, batch: TrainBatch) -> dict[str, float]:
        losses, clip_losses = [], []
        iters = 0
        for _ in range(self.cfg.train_pi_iters):
            self.pi_optim.zero_grad()
            loss, loss_clip, kl = self.policy_loss(batch, rollout)
            losses.append(loss.item())
            clip_losses.append(loss_clip.item())
            if kl.item() > 1.5 * self.cfg.target_kl:
                break  # early stopping on the KL of the current policy (SpinningUp)
            loss.backward()
            self.pi_optim.step()
            iters += 1
        kl, ent = self.kl_and_entropy(self.actor, batch)
        stats = {
            "loss_pi": float(np.mean(losses)),  # mean over the update's iterations
            "loss_pg": float(np.mean(clip_losses)),
            "kl": kl,
            "entropy": ent,
            "pi_iters": iters,
        }
        return stats
