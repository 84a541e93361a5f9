"""Vanilla policy gradient (SpinningUp VPG): one Adam step on -mean(log pi(a|s) * A) per epoch."""

from __future__ import annotations

import torch

from paper_repro.algos.base import Algorithm
from paper_repro.algos.configs import VPGConfig
from paper_repro.envs import EnvSpec
from paper_repro.rollout import Rollout, TrainBatch


class VPG(Algorithm):
    cfg: VPGConfig

    def __init__(self, cfg: VPGConfig, spec: EnvSpec):
        super().__init__(cfg, spec)
        self.pi_optim = torch.optim.Adam(self.actor.parameters(), lr=cfg.pi_lr)
        self.optimizers["pi"] = self.pi_optim

    def policy_loss(self, batch: TrainBatch, rollout: Rollout) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (total loss, plain policy-gradient loss); subclasses add terms to the first."""
        logp = self.actor.log_prob(batch.obs, batch.act)
        loss = -(logp * batch.adv).mean()
        return loss + self.extra_policy_loss(logp, rollout), loss

    def extra_policy_loss(self, logp: torch.Tensor, rollout: Rollout) -> torch.Tensor | float:
        return 0.0

    def update_policy(self, rollout: Rollout, batch: TrainBatch) -> dict[str, float]:
        self.pi_optim.zero_grad()
        loss, loss_pg = self.policy_loss(batch, rollout)
        loss.backward()
        self.pi_optim.step()
        kl, ent = self.kl_and_entropy(self.actor, batch)
        stats = {
            "loss_pi": loss.item(),
            "loss_pg": loss_pg.item(),
            "kl": kl,
            "entropy": ent,
            "pi_iters": 1,
        }
        return stats
