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


class FrozenGaussianPolicy:
    """A numpy copy of a GaussianActor for the rollout: same maths, ~6x less overhead per call.

    One epoch's actions come from one fixed policy, so the weights are copied once per rollout.
    Forward in float32 like torch; log-probabilities from the standard-normal draws,
    log pi(a|s) = sum_j (-eps_j^2 / 2 - log_std_j - log(2 pi) / 2).
    """

    _HALF_LOG_2PI = 0.5 * np.log(2.0 * np.pi)

    def __init__(self, actor: GaussianActor):
        linears = [m for m in actor.mu_net if isinstance(m, nn.Linear)]
        self.layers = [
            (m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy()) for m in linears
        ]
        act = [m for m in actor.mu_net if not isinstance(m, nn.Linear)]
        self.activation = np.tanh if not act or isinstance(act[0], nn.Tanh) else _relu
        self.log_std = actor.log_std.detach().numpy().astype(np.float32).copy()
        self.std = np.exp(self.log_std)

    def mean(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, dtype=np.float32)
        for i, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if i < len(self.layers) - 1:
                h = self.activation(h)
        return h

    def act(self, obs: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Sample a ~ pi(.|obs) for a batch (B, obs_dim): (actions (B, A) float64, log-probs (B,))."""
        mu = self.mean(obs)
        eps = rng.standard_normal(mu.shape, dtype=np.float32)
        a = mu + self.std * eps
        logp = (-0.5 * eps.astype(np.float64) ** 2 - self.log_std - self._HALF_LOG_2PI).sum(-1)
        return a.astype(np.float64), logp


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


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
