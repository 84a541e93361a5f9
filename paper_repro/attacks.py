"""Adversarial observation attacks, batched over environment copies.

Every attack takes observations ``obs`` of shape (B, obs_dim) (any float dtype; the result has the
same dtype) and returns perturbed observations of the same shape that the *policy* then sees; the
simulator keeps the true state. Gradients are taken through the float32 networks.

* :func:`fgsm` -- the paper's Appendix C attack as the authors' code defines it:
  ``o' = o - eps * g / ||g||_2`` with ``g = grad_o ||mu(o)||_2`` (one step, L2 budget; the
  perturbation has L2 norm exactly eps, or is zero where g = 0).
* :func:`critic_attack` -- SA-PPO's "critic" attack: L-inf PGD minimising the agent's own critic
  V(o'), ``steps`` signed-gradient steps of ``eps / steps`` from o, each projected onto the ball
  ``||o' - o||_inf <= eps``.
* :func:`mad_attack` -- SA-PPO's "MAD"/action attack: L-inf PGD maximising
  ``KL(pi(.|o) || pi(.|o'))`` between the Gaussian policies. Its gradient at o' = o is zero, so it
  starts from a uniform random point of the ball.
* :func:`uniform_noise` -- SA-PPO's "random" attack: a uniform point of the L-inf ball (the
  baseline an attack must beat).

Units. SA-PPO (Zhang et al. 2020) attacks *normalised* observations (running mean/std), so its eps
(Hopper 0.075, Walker2d 0.05, HalfCheetah and Ant 0.15) is in units of each coordinate's standard
deviation. Our policies see raw observations (no normalisation, as SpinningUp and the paper), so
**eps here is in raw observation units**: the same eps is a large perturbation of a coordinate
with small spread (a joint angle) and a small one of a coordinate with large spread (a joint
velocity), and our numbers are not comparable to SA-PPO's tables. To mimic SA-PPO, scale eps per
coordinate by the observations' standard deviation (not done here).
"""

from __future__ import annotations

import torch
from torch.distributions import kl_divergence

from paper_repro.nets import Critic, GaussianActor


def _check(obs: torch.Tensor, eps: float, steps: int | None = None) -> None:
    if obs.ndim != 2:
        raise ValueError(f"obs must have shape (B, obs_dim); got {tuple(obs.shape)}")
    if not eps >= 0:
        raise ValueError(f"attack budget eps must be >= 0; got {eps}")
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be >= 1; got {steps}")


def _grad_wrt_input(fn, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(value, d sum(value) / d x) with x float32; the networks' parameters get no gradients."""
    x = x.detach().to(torch.float32).requires_grad_(True)
    with torch.enable_grad():
        val = fn(x)
        (g,) = torch.autograd.grad(val.sum(), x)
    return val.detach(), g


def fgsm(actor: GaussianActor, obs: torch.Tensor, eps: float) -> torch.Tensor:
    """``o - eps * g / ||g||_2``, ``g = grad_o ||mu(o)||_2`` per row. (B, obs_dim) -> same.

    Rows with g = 0 are returned unchanged. The step is computed in ``obs``'s dtype, so for
    float64 input ``||o' - o||_2 = eps`` to ~1e-15 relative.
    """
    _check(obs, eps)
    if eps == 0:
        return obs.clone()
    _, g = _grad_wrt_input(lambda x: actor.mu_net(x).norm(dim=-1), obs)
    g = g.to(obs.dtype)
    norm = g.norm(dim=-1, keepdim=True)
    direction = torch.where(norm > 0, g / norm.clamp_min(torch.finfo(obs.dtype).tiny), 0.0)
    return obs - eps * direction


def _pgd(
    objective,
    obs: torch.Tensor,
    eps: float,
    steps: int,
    step_size: float | None,
    start: torch.Tensor | None,
) -> torch.Tensor:
    """Signed-gradient *descent* on ``objective`` (per row), projected to the L-inf eps ball."""
    delta = torch.zeros_like(obs) if start is None else (eps * start.to(obs.dtype)).clamp(-eps, eps)
    if eps == 0:
        return obs.clone()
    alpha = eps / steps if step_size is None else float(step_size)
    for _ in range(steps):
        _, g = _grad_wrt_input(objective, obs + delta)
        delta = (delta - alpha * torch.sign(g).to(obs.dtype)).clamp(-eps, eps)
    return obs + delta


def critic_attack(
    critic: Critic,
    obs: torch.Tensor,
    eps: float,
    steps: int = 10,
    step_size: float | None = None,
) -> torch.Tensor:
    """L-inf PGD minimising V(o'): ``steps`` steps of ``eps / steps`` from o. (B, obs_dim)."""
    _check(obs, eps, steps)
    return _pgd(lambda x: critic(x), obs, eps, steps, step_size, None)


def policy_kl(actor: GaussianActor, obs: torch.Tensor, perturbed: torch.Tensor) -> torch.Tensor:
    """``KL(pi(.|o) || pi(.|o'))`` per row, summed over action dimensions. Shape (B,)."""
    with torch.no_grad():
        p = actor.distribution(obs.to(torch.float32))
        q = actor.distribution(perturbed.to(torch.float32))
        return kl_divergence(p, q).sum(-1)


def mad_attack(
    actor: GaussianActor,
    obs: torch.Tensor,
    eps: float,
    steps: int = 10,
    step_size: float | None = None,
    start: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """L-inf PGD maximising ``KL(pi(.|o) || pi(.|o'))`` from a random start. (B, obs_dim).

    ``start``: uniform draws in [-1, 1] of shape (B, obs_dim) (the start is o + eps * start), so
    callers can seed each row separately; otherwise drawn with ``generator``.
    """
    _check(obs, eps, steps)
    if start is None:
        start = torch.rand(obs.shape, generator=generator, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        clean = actor.distribution(obs.to(torch.float32))
        clean = torch.distributions.Normal(clean.loc.detach(), clean.scale.detach())

    def neg_kl(x: torch.Tensor) -> torch.Tensor:
        return -kl_divergence(clean, actor.distribution(x)).sum(-1)

    return _pgd(neg_kl, obs, eps, steps, step_size, start)


def uniform_noise(obs: torch.Tensor, eps: float, start: torch.Tensor) -> torch.Tensor:
    """``o + eps * u`` with ``u`` uniform in [-1, 1]^obs_dim given as ``start`` (B, obs_dim)."""
    _check(obs, eps)
    return obs + eps * start.to(obs.dtype)
