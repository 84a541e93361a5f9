"""TRPO (Schulman et al. 2015) with SpinningUp's settings: natural gradient by conjugate gradient
on the Fisher (KL Hessian) with damping, then a backtracking line search on KL <= delta and
surrogate improvement."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch.distributions import kl_divergence
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from paper_repro.algos.base import Algorithm
from paper_repro.algos.configs import TRPOConfig
from paper_repro.envs import EnvSpec
from paper_repro.rollout import Rollout, TrainBatch


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int, tol: float = 1e-10
) -> torch.Tensor:
    """Approximately solve A x = b for symmetric positive definite A given as ``matvec``."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r @ r
    for _ in range(iters):
        ap = matvec(p)
        step = rr / (p @ ap)
        x += step * p
        r -= step * ap
        rr_new = r @ r
        if rr_new < tol:
            break
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


class TRPO(Algorithm):
    cfg: TRPOConfig

    def __init__(self, cfg: TRPOConfig, spec: EnvSpec):
        super().__init__(cfg, spec)

    def _surrogate(self, batch: TrainBatch) -> torch.Tensor:
        logp = self.actor.log_prob(batch.obs, batch.act)
        return (torch.exp(logp - batch.logp_old) * batch.adv).mean()

    def _mean_kl(self, batch: TrainBatch, old) -> torch.Tensor:
        return kl_divergence(old, self.actor.distribution(batch.obs)).sum(-1).mean()

    def update_policy(self, rollout: Rollout, batch: TrainBatch) -> dict[str, float]:
        params = list(self.actor.parameters())
        with torch.no_grad():
            d = self.actor.distribution(batch.obs)
            old = torch.distributions.Normal(d.loc.clone(), d.scale.clone(), validate_args=False)
        surr = self._surrogate(batch)
        g = parameters_to_vector(torch.autograd.grad(surr, params))

        def fisher_vector(v: torch.Tensor) -> torch.Tensor:
            kl = self._mean_kl(batch, old)
            grad_kl = parameters_to_vector(torch.autograd.grad(kl, params, create_graph=True))
            hv = parameters_to_vector(torch.autograd.grad(grad_kl @ v, params))
            return hv + self.cfg.damping * v

        x = conjugate_gradient(fisher_vector, g, self.cfg.cg_iters)
        step_size = torch.sqrt(2 * self.cfg.delta / (x @ fisher_vector(x) + 1e-12))
        theta_old = parameters_to_vector(params).detach().clone()
        accepted_at = -1
        with torch.no_grad():
            for j in range(self.cfg.backtrack_iters):
                vector_to_parameters(
                    theta_old + (self.cfg.backtrack_coeff**j) * step_size * x, params
                )
                kl_new = self._mean_kl(batch, old).item()
                if kl_new <= self.cfg.delta and self._surrogate(batch).item() >= surr.item():
                    accepted_at = j
                    break
            else:
                vector_to_parameters(theta_old, params)  # no acceptable step: keep the old policy
        kl, ent = self.kl_and_entropy(self.actor, batch)
        stats = {
            "loss_pi": -surr.item(),
            "loss_pg": -surr.item(),
            "kl": kl,
            "entropy": ent,
            "pi_iters": accepted_at + 1,
            "backtrack": accepted_at,
        }
        return stats
