"""CPPO as the paper's Appendix A writes it: PPO's clipped objective plus the trajectory-level
CVaR penalty of the Lagrangian (4), with eta, lambda and beta updated once per epoch.

Per epoch (Appendix A, Algorithm 1):
  1. N trajectories with pi_theta                                 (collect_rollout)
  2. D(xi_i) and advantages A_i^t                                 (prepare)
  3. theta: PPO-clip steps on  -surrogate + (1/N) sum_i c_i log P_theta(xi_i),
     c_i = lambda/(1-alpha) (eta - D_i)^+                          (extra_policy_loss)
  4. eta, lambda: one step each at the values step 3 used; lambda >= 0
  5. beta <- mean of the worst K of the N returns                 (CVaRLagrangian.end_epoch)
"""

from __future__ import annotations

from typing import Any

import torch

from paper_repro.algos.configs import CPPOConfig
from paper_repro.algos.ppo import PPO
from paper_repro.cvar_lagrangian import CVaRLagrangian, step_weights_from
from paper_repro.envs import EnvSpec
from paper_repro.rollout import Rollout, TrainBatch


class CVaRPenaltyMixin:
    """The CVaR Lagrangian terms, shared verbatim by CPPO (PPO base) and PG-CMDP (VPG base)."""

    cvar: CVaRLagrangian
    _step_weights: torch.Tensor
    _num_traj: int

    def init_cvar(self, cfg) -> None:
        self.cvar = CVaRLagrangian(cfg)

    def extra_policy_loss(self, logp: torch.Tensor, rollout: Rollout) -> torch.Tensor:
        return self.cvar.penalty_loss(logp, self._step_weights, self._num_traj)

    def update_policy(self, rollout: Rollout, batch: TrainBatch) -> dict[str, float]:
        returns = rollout.complete_returns()
        self.cvar.begin_epoch(returns)
        weights = self.cvar.trajectory_weights(returns)
        steps = step_weights_from(rollout.traj_id, rollout.trajectories, weights)
        self._step_weights = torch.as_tensor(steps.reshape(-1), dtype=torch.float32)
        self._num_traj = len(returns)
        before = self.cvar.stats()  # eta, lambda, beta used by this epoch's policy step
        stats = super().update_policy(rollout, batch)  # type: ignore[misc]
        extra = self.cvar.end_epoch(returns)
        return {**stats, **before, **extra, "penalised_traj": int((weights > 0).sum())}

    def extra_state(self) -> dict[str, Any]:
        return {"cvar": self.cvar.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.cvar.load_state_dict(state["cvar"])


class CPPO(CVaRPenaltyMixin, PPO):
    cfg: CPPOConfig

    def __init__(self, cfg: CPPOConfig, spec: EnvSpec):
        PPO.__init__(self, cfg, spec)
        self.init_cvar(cfg)
