"""Fully connected pressure-force network, Xavier initialisation and cost (thesis 4.2, 4.3.2).

Shapes: inputs x [B, n_in] and targets y [B, n_out] are normalised (dimensionless).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

DEFAULT_HIDDEN = (20, 20, 20)


class MLP(nn.Module):
    """n_in -> hidden tanh layers -> n_out linear outputs (thesis: 18 -> 20 -> 20 -> 20 -> 2)."""

    def __init__(self, n_in: int, hidden: Sequence[int] = DEFAULT_HIDDEN, n_out: int = 2):
        super().__init__()
        self.sizes = (int(n_in), *(int(h) for h in hidden), int(n_out))
        if min(self.sizes) < 1:
            raise ValueError(f"layer sizes must be positive, got {self.sizes}")
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(self.sizes[:-1], self.sizes[1:]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for linear in self.linears[:-1]:
            x = torch.tanh(linear(x))
        return self.linears[-1](x)


def xavier_init_(net: MLP, generator: torch.Generator | None = None) -> None:
    """Weights ~ U(-r, r), r = sqrt(6 / (n_in + n_out)) per layer (Glorot & Bengio); biases 0."""
    with torch.no_grad():
        for linear in net.linears:
            r = math.sqrt(6.0 / (linear.in_features + linear.out_features))
            linear.weight.uniform_(-r, r, generator=generator)
            linear.bias.zero_()


def c0_sum(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sum over samples of C0 = |y - y_p|^2 / 2, accumulated in float64 (scalar)."""
    return 0.5 * (pred - target).square().sum(dtype=torch.float64)


def l2_term(net: MLP, l2_lambda: float, n_train: int) -> torch.Tensor:
    """lambda / (2 n) * sum of squared weights (biases excluded), n = training-set size."""
    return l2_lambda / (2.0 * n_train) * sum(linear.weight.square().sum() for linear in net.linears)


def cost(net: MLP, x: torch.Tensor, y: torch.Tensor, l2_lambda: float, n_train: int) -> torch.Tensor:
    """Thesis cost C = C0 (mean over the batch) + L2 term; differentiable reference for `cost_grad_`."""
    pred = net(x)
    return 0.5 * (pred - y).square().sum() / x.shape[0] + l2_term(net, l2_lambda, n_train)


def cost_grad_(net: MLP, x: torch.Tensor, y: torch.Tensor, grads: Sequence[torch.Tensor]) -> None:
    """Write d(C0 batch mean)/d(parameter) into ``grads`` (weight, bias per layer, in order).

    Hand-written backpropagation: for this tiny network autograd's per-node bookkeeping costs
    more than the arithmetic, and writing straight into preallocated (flat) buffers lets a
    single fused Adam step update every parameter. The L2 gradient (lambda / n) w is added by
    the caller. Must be called under ``torch.no_grad()``.
    """
    linears = net.linears
    acts = [x]
    h = x
    for k, linear in enumerate(linears):
        h = torch.addmm(linear.bias, h, linear.weight.t())
        if k < len(linears) - 1:
            h = torch.tanh(h)
        acts.append(h)
    d = (h - y).mul_(1.0 / x.shape[0])  # dC0/d(output)
    for k in range(len(linears) - 1, -1, -1):
        torch.mm(d.t(), acts[k], out=grads[2 * k])
        torch.sum(d, dim=0, out=grads[2 * k + 1])
        if k > 0:
            # tanh'(a) = 1 - tanh(a)^2, from the stored activation in one kernel.
            d = torch.ops.aten.tanh_backward(torch.mm(d, linears[k].weight), acts[k])
