"""Fully connected pressure-force network and its Xavier initialisation (thesis 4.2, 4.3.2).

Shapes: inputs x [B, n_in] and outputs [B, n_out] are normalised (dimensionless).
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
