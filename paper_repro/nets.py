"""SpinningUp's MLP actor-critic: separate Gaussian actor and value critic, state-independent log-std.

Shapes: observations (B, obs_dim) float32; actions (B, act_dim); values (B,).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn
from torch.distributions import Normal

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


def mlp(sizes: Sequence[int], activation: str) -> nn.Sequential:
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}; got {activation!r}")
    layers: list[nn.Module] = []
    for j in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[j], sizes[j + 1]))
        if j < len(sizes) - 2:
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class GaussianActor(nn.Module):
    """pi(a|s) = N(mu(s), diag(exp(log_std))^2); log_std a free parameter, initialised at -0.5."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        activation: str,
        log_std_init: float,
    ):
        super().__init__()
        self.mu_net = mlp([obs_dim, *hidden, act_dim], activation)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def distribution(self, obs: torch.Tensor) -> Normal:
        # No argument validation: it costs time on every call, and NaNs are caught by the trainer.
        return Normal(self.mu_net(obs), torch.exp(self.log_std), validate_args=False)

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """log pi(a|s), summed over action dimensions. Shape (B,)."""
        return self.distribution(obs).log_prob(act).sum(-1)

    @torch.no_grad()
    def act(
        self, obs: np.ndarray, generator: torch.Generator | None = None, deterministic: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sample actions for a batch of observations. Returns (actions (B, A), log-probs (B,))."""
        o = torch.as_tensor(obs, dtype=torch.float32)
        mu = self.mu_net(o)
        std = torch.exp(self.log_std)
        if deterministic:
            a = mu
        else:
            a = mu + std * torch.randn(mu.shape, generator=generator)
        logp = Normal(mu, std, validate_args=False).log_prob(a).sum(-1)
        return a.numpy().astype(np.float64), logp.numpy().astype(np.float64)


class Critic(nn.Module):
    """V(s). Output shape (B,)."""

    def __init__(self, obs_dim: int, hidden: Sequence[int], activation: str):
        super().__init__()
        self.v_net = mlp([obs_dim, *hidden, 1], activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.v_net(obs).squeeze(-1)

    @torch.no_grad()
    def values(self, obs: np.ndarray) -> np.ndarray:
        return self.forward(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)
