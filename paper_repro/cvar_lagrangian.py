"""The CVaR Lagrangian of the paper's problem (4), shared by CPPO and PG-CMDP.

    max_{lambda >= 0} min_{theta, eta} L(theta, eta, lambda)
    L = -J(pi_theta) + lambda * ( E[(eta - D)^+] / (1 - alpha) - eta + beta )

Per epoch, from the returns D(xi_1..N) of the epoch's N complete trajectories (Appendix A):

    eta    <- eta    - lr_eta    * ( -lambda + lambda / (N (1 - alpha)) * sum_i 1{eta >= D_i} )
    theta  <- theta  - lr_theta  * ( (1/N) sum_i grad log P(xi_i) * lambda/(1-alpha) (eta - D_i)^+
                                     - grad surrogate )
    lambda <- max(0, lambda + lr_lambda * ( sum_i (eta - D_i)^+ / (N (1 - alpha)) - eta + beta ))
    beta   <- mean of the worst K of the N returns (K/N > 1 - alpha), for the next epoch

All gradients are taken at the epoch's (theta_k, eta_k, lambda_k): eta and lambda move after the
policy step, with the values the policy step used.

``eta_rule = "quantile"`` (our option, not the paper's) replaces the eta step: at the start of
each epoch eta is set to the (1 - alpha) lower quantile of that epoch's complete returns, which
minimises the empirical Lagrangian over eta exactly for any lambda > 0 (Rockafellar-Uryasev: the
minimiser of E[(eta - D)^+] / (1 - alpha) - eta is the (1 - alpha) quantile of D), so it needs
no step size. The paper writes "+ grad min(ratio A, ...)"
inside a descent step, which would *minimise* PPO's surrogate; we follow the evident intent
(maximise the surrogate, descend on the penalty) and say so in the README.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from paper_repro.algos.configs import CVaRConfig
from paper_repro.risk import lower_tail_var, worst_k_mean


@dataclass
class CVaRState:
    eta: float | None
    lam: float
    beta: float | None


class CVaRLagrangian:
    """Holds eta, lambda, beta and computes the trajectory-level penalty of CPPO / PG-CMDP."""

    def __init__(self, cfg: CVaRConfig):
        self.cfg = cfg
        self.state = CVaRState(eta=cfg.eta_init, lam=cfg.lambda_init, beta=cfg.beta_init)

    # -- the three gradients of Appendix B.5, on an empirical batch of returns ------------------
    def grad_eta(self, returns: np.ndarray) -> float:
        """dL/deta = lambda / (1 - alpha) * mean 1{eta >= D} - lambda (semi-gradient, q = 1)."""
        a, s = self.cfg.alpha, self.state
        return s.lam / (1.0 - a) * float(np.mean(s.eta >= returns)) - s.lam

    def grad_lambda(self, returns: np.ndarray) -> float:
        """dL/dlambda = mean (eta - D)^+ / (1 - alpha) - eta + beta."""
        a, s = self.cfg.alpha, self.state
        return float(np.mean(np.maximum(s.eta - returns, 0.0))) / (1.0 - a) - s.eta + s.beta

    def trajectory_weights(self, returns: np.ndarray) -> np.ndarray:
        """c_i = lambda / (1 - alpha) * (eta - D_i)^+, the weight of grad log P(xi_i) in dL/dtheta."""
        a, s = self.cfg.alpha, self.state
        return s.lam / (1.0 - a) * np.maximum(s.eta - returns, 0.0)

    # -- per-epoch bookkeeping ------------------------------------------------------------------
    def begin_epoch(self, returns: np.ndarray) -> None:
        """Initialise eta and beta from the first epoch's returns when the config leaves them None;
        with ``eta_rule = "quantile"``, set eta from this epoch's returns every epoch."""
        if len(returns) == 0:
            raise RuntimeError(
                "no complete trajectory in this epoch: the CVaR terms need at least one; "
                "raise steps_per_epoch / num_envs to at least max_ep_len"
            )
        if self.state.eta is None or self.cfg.eta_rule == "quantile":
            self.state.eta = lower_tail_var(returns, self.cfg.alpha)
        if self.state.beta is None:
            self.state.beta = self.beta_from(returns)

    def beta_from(self, returns: np.ndarray) -> float:
        k = max(1, math.ceil(self.cfg.beta_fraction * len(returns)))
        return worst_k_mean(returns, k)

    def end_epoch(self, returns: np.ndarray) -> dict[str, float]:
        """eta and lambda steps (at the values the policy step used), then beta for next epoch."""
        g_eta, g_lam = self.grad_eta(returns), self.grad_lambda(returns)
        if self.cfg.eta_rule == "gradient":  # "quantile": set again from the next epoch's returns
            self.state.eta = self.state.eta - self.cfg.eta_lr * g_eta
        self.state.lam = max(0.0, self.state.lam + self.cfg.lambda_lr * g_lam)  # project to >= 0
        self.state.beta = self.beta_from(returns)
        return {"grad_eta": g_eta, "constraint": g_lam}

    def penalty_loss(
        self, logp: torch.Tensor, step_weights: torch.Tensor, num_trajectories: int
    ) -> torch.Tensor:
        """The theta part of the penalty whose gradient is (1/N) sum_i c_i grad log P(xi_i).

        ``step_weights`` holds c_i at every step of trajectory i (0 on cut trajectories), so
        ``sum_t w_t log pi(a_t|s_t) = sum_i c_i log P(xi_i)`` up to the theta-free dynamics terms.
        """
        total = (step_weights * logp).sum()
        if self.cfg.penalty_normalization == "trajectory":
            return total / max(num_trajectories, 1)
        return total / logp.numel()

    def stats(self) -> dict[str, float]:
        return {k: (float("nan") if v is None else float(v)) for k, v in asdict(self.state).items()}

    def state_dict(self) -> dict[str, float | None]:
        return asdict(self.state)

    def load_state_dict(self, d: dict[str, float | None]) -> None:
        self.state = CVaRState(**d)


def step_weights_from(
    rollout_traj_id: np.ndarray, trajectories: list, weights: np.ndarray
) -> np.ndarray:
    """Spread per-trajectory weights over steps; cut trajectories get 0. Returns shape of traj_id."""
    per_traj = np.zeros(len(trajectories))
    complete = np.array([tr.complete for tr in trajectories], dtype=bool)
    per_traj[complete] = weights
    return per_traj[rollout_traj_id]
