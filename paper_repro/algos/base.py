"""What every algorithm shares: the actor-critic, the critic fit, advantages, checkpoint state.

Algorithms are one level deep: each subclass writes only its policy update (the part where the
math differs); rollouts and advantages come from :mod:`paper_repro.rollout`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from paper_repro.algos.configs import BaseConfig
from paper_repro.envs import EnvSpec
from paper_repro.nets import Critic, GaussianActor
from paper_repro.rollout import (
    Rollout,
    TrainBatch,
    evaluate_values,
    gae_advantages,
    make_train_batch,
    next_values,
)


class Algorithm:
    """Actor, critic and the critic's optimiser; subclasses add the policy update."""

    def __init__(self, cfg: BaseConfig, spec: EnvSpec):
        self.cfg = cfg
        self.actor = GaussianActor(
            spec.obs_dim, spec.act_dim, cfg.hidden, cfg.activation, cfg.log_std_init
        )
        self.critic = Critic(spec.obs_dim, cfg.hidden, cfg.activation)
        self.v_optim = torch.optim.Adam(self.critic.parameters(), lr=cfg.vf_lr)
        self.optimizers: dict[str, torch.optim.Optimizer] = {"v": self.v_optim}

    # -- shared pieces ----------------------------------------------------------------------------
    def advantages(self, rollout: Rollout) -> tuple[np.ndarray, np.ndarray]:
        """GAE advantages and value targets, (E, T) each. Overridden where the math differs."""
        return gae_advantages(
            rollout.rew,
            rollout.val,
            next_values(rollout),
            rollout.end,
            self.cfg.gamma,
            self.cfg.gae_lambda,
        )

    def begin_epoch(self, rollout: Rollout) -> None:
        """Hook before the advantages are computed (cppo-code's lambda step)."""

    def prepare(self, rollout: Rollout) -> TrainBatch:
        """V(s_t) with the critic fitted last epoch, advantages and value targets, as a batch."""
        self.begin_epoch(rollout)
        evaluate_values(rollout, self.critic)
        adv, ret = self.advantages(rollout)
        return make_train_batch(rollout, adv, ret)

    def fit_value(self, batch: TrainBatch) -> dict[str, float]:
        """train_v_iters full-batch Adam steps on (V(s) - R)^2 (Appendix A's phi update)."""
        losses = []
        for _ in range(self.cfg.train_v_iters):
            self.v_optim.zero_grad()
            loss = ((self.critic(batch.obs) - batch.ret) ** 2).mean()
            loss.backward()
            self.v_optim.step()
            losses.append(loss.item())
        return {"loss_v": float(np.mean(losses)), "loss_v_last": losses[-1]}

    @staticmethod
    def kl_and_entropy(actor: GaussianActor, batch: TrainBatch) -> tuple[float, float]:
        """Sample estimate of KL(pi_old || pi) and the policy entropy, both per-sample means."""
        with torch.no_grad():
            logp = actor.log_prob(batch.obs, batch.act)
            kl = (batch.logp_old - logp).mean().item()
            ent = actor.distribution(batch.obs[:1]).entropy().sum(-1).mean().item()
        return kl, ent

    # -- the part that differs --------------------------------------------------------------------
    def update_policy(self, rollout: Rollout, batch: TrainBatch) -> dict[str, float]:
        """The policy step on a prepared batch; returns its statistics.

        It reads only the actor and the batch, so the critic fit on the same batch may run at the
        same time (the trainer does that; see ``pipeline_value_fit``).
        """
        raise NotImplementedError

    def update(self, rollout: Rollout) -> dict[str, float]:
        """One epoch's update: advantages, the policy step, then the critic fit (Appendix A)."""
        batch = self.prepare(rollout)
        stats = self.update_policy(rollout, batch)
        return {**stats, **self.fit_value(batch)}

    # -- checkpoint state (tensors go to safetensors, the rest to JSON) ----------------------------
    def extra_state(self) -> dict[str, Any]:
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        pass
