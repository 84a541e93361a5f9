"""Batched critic fits for a seed group: the K runs' critics fitted as one computation.

Each run's critic is the same MLP (``paper_repro.nets.Critic``) with its own weights. Stacking
them, the K fits of ``train_v_iters`` full-batch Adam steps on ``mean((V(s) - R)^2)`` become one
batched forward and backward pass per iteration (``baddbmm``/``bmm`` over the run axis, the
backward written out by hand: a few large calls instead of K times autograd's many small
ones), and one Adam step with the operations of ``torch.optim.Adam`` (single-tensor, no
amsgrad, no weight decay) on the stacked moments. Afterwards every run's critic and Adam state
hold their own slice, so checkpoints are exactly those of the single-run trainer.

The batched kernels sum in another order than the single-run ``addmm`` path, so the fitted
weights agree with a single-run fit to float rounding, not bit for bit (``tests/test_group.py``
measures it); ``meta.json`` records which trainer made a run.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from paper_repro.algos.base import Algorithm
from paper_repro.rollout import TrainBatch


def _layers(critic: nn.Module) -> list[nn.Linear]:
    return [m for m in critic.v_net if isinstance(m, nn.Linear)]


def _stacked_state(
    algorithms: list[Algorithm],
) -> tuple[
    list[torch.Tensor], list[list[torch.Tensor]], list[tuple[torch.Tensor, torch.Tensor]], float
]:
    """The critics' parameters stacked over runs (weights (K, out, in), biases (K, out)), the
    runs' own parameters behind each, their Adam moments stacked alike, and the Adam step
    count they share."""
    optims = [a.v_optim for a in algorithms]
    per_run = [_layers(a.critic) for a in algorithms]
    params: list[torch.Tensor] = []
    owners: list[list[torch.Tensor]] = []  # the runs' own parameters behind each stacked one
    for j in range(len(per_run[0])):
        for attr in ("weight", "bias"):
            ps = [getattr(layers[j], attr) for layers in per_run]
            owners.append(ps)
            params.append(torch.stack([p.detach() for p in ps]).clone())
    # A run whose optimiser has not stepped yet starts from zeros, as Adam's lazy state does.
    moments, steps = [], set()
    for ps in owners:
        states = [opt.state.get(p, {}) for opt, p in zip(optims, ps, strict=True)]
        steps |= {float(s["step"]) if s else 0.0 for s in states}

        def stacked(key: str, states=states, ps=ps) -> torch.Tensor:
            return torch.stack(
                [s[key] if s else torch.zeros_like(p) for s, p in zip(states, ps, strict=True)]
            )

        moments.append((stacked("exp_avg"), stacked("exp_avg_sq")))
    if len(steps) != 1:
        raise RuntimeError(
            f"the critics' Adam step counts differ ({sorted(steps)}): a seed group fits runs that "
            "are at the same epoch"
        )
    return params, owners, moments, steps.pop()


def _write_back(
    params: list[torch.Tensor],
    moments: list[tuple[torch.Tensor, torch.Tensor]],
    owners: list[list[torch.Tensor]],
    optims: list[torch.optim.Optimizer],
    step: float,
) -> None:
    """The fitted stacked parameters and moments back into every run's critic and optimiser."""
    with torch.no_grad():
        for stacked, (m, v), ps in zip(params, moments, owners, strict=True):
            for k, (p, opt) in enumerate(zip(ps, optims, strict=True)):
                p.copy_(stacked[k])
                opt.state[p] = {
                    "step": torch.tensor(float(step)),
                    "exp_avg": m[k].clone(),
                    "exp_avg_sq": v[k].clone(),
                }


def fit_values(algorithms: list[Algorithm], batches: list[TrainBatch]) -> list[dict[str, float]]:
    """Fit every algorithm's critic on its batch, all at once; returns each run's loss stats
    (``loss_v``: mean over the iterations, ``loss_v_last``), as ``Algorithm.fit_value`` does."""
    if len(algorithms) != len(batches) or not algorithms:
        raise ValueError("one batch per algorithm, and at least one")
    cfg = algorithms[0].cfg
    if cfg.activation not in ("tanh", "relu"):
        raise ValueError(f"the batched critic fit supports tanh and relu; got {cfg.activation!r}")
    optims = [a.v_optim for a in algorithms]
    group = optims[0].param_groups[0]
    lr, (beta1, beta2), eps = group["lr"], group["betas"], group["eps"]
    params, owners, moments, step = _stacked_state(algorithms)
    n_layers = len(params) // 2
    x = torch.stack([b.obs for b in batches])  # (K, N, obs)
    target = torch.stack([b.ret for b in batches])  # (K, N)
    n = x.shape[1]
    tanh = cfg.activation == "tanh"
    losses = []
    for _ in range(cfg.train_v_iters):
        # Forward, keeping each layer's input and output.
        acts = [x]
        h = x
        for j in range(n_layers):
            w, b = params[2 * j], params[2 * j + 1]
            z = torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2))
            if j < n_layers - 1:
                z = z.tanh_() if tanh else z.relu_()  # in place: z is not needed again
            h = z
            acts.append(h)
        err = acts[-1].squeeze(-1) - target  # (K, N)
        losses.append((err * err).mean(dim=1))
        # Backward by hand: d mean((v - R)^2) / dv = 2 (v - R) / N.
        grads: list[torch.Tensor] = [torch.empty(0)] * len(params)
        g = (err * (2.0 / n)).unsqueeze(-1)  # (K, N, 1)
        for j in range(n_layers - 1, -1, -1):
            w = params[2 * j]
            grads[2 * j] = torch.bmm(g.transpose(1, 2), acts[j])
            grads[2 * j + 1] = g.sum(dim=1)
            if j:
                g = torch.bmm(g, w)
                out = acts[j]
                # tanh' = 1 - tanh^2 in one fused pass (what autograd uses); relu' = [out > 0]
                g = torch.ops.aten.tanh_backward(g, out) if tanh else g * (out > 0)
        # torch.optim.Adam's single-tensor step, with the same operations in the same order.
        step += 1
        step_size = lr / (1 - beta1**step)
        bias2_sqrt = (1 - beta2**step) ** 0.5
        for p, gr, (m, v) in zip(params, grads, moments, strict=True):
            m.lerp_(gr, 1 - beta1)
            v.mul_(beta2).addcmul_(gr, gr, value=1 - beta2)
            denom = (v.sqrt() / bias2_sqrt).add_(eps)
            p.addcdiv_(m, denom, value=-step_size)
    _write_back(params, moments, owners, optims, step)
    history = torch.stack(losses).tolist()  # (iters, K) python floats, as fit_value logs them
    return [
        {"loss_v": float(np.mean([h[k] for h in history])), "loss_v_last": history[-1][k]}
        for k in range(len(algorithms))
    ]
