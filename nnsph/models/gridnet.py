"""Mirror-equivariant U-Net of the learned grid simulator (`nnsph.gridsim`).

Fields on a grid (B, C, nx, ny) are of two kinds under the left-right mirror M (x -> -x,
index i -> nx - 1 - i): *even* channels (volume fraction, y-velocities, flags) map to their
flipped copy, *odd* channels (x-velocities) to minus their flipped copy. Every layer maps
(even, odd) channels to (even, odd) channels and commutes with M by construction (weight
tying, no averaging at inference), so f(M z) = M f(z) to round-off:

- 3x3 convolution: kernels between channels of the same kind are mirror-symmetric in x,
  W(-k) = W(k); kernels between kinds are antisymmetric, W(-k) = -W(k). Free parameters P
  give W = (P + flip_x P) / 2 or (P - flip_x P) / 2. Odd channels get no bias.
- Non-linearity: the odd function z sigmoid(|z|) on every channel (an odd function maps odd
  channels to odd ones and even ones to even ones).
- 2 x 2 average pooling and nearest up-sampling commute with M on grids whose width is a
  multiple of 2^(levels - 1) (the caller's windows are); skip connections concatenate kinds.
- Zero padding is mirror-symmetric.

Half of each level's channels are even, half odd; default widths (8, 16, 32). Inputs and
outputs: even channels first, then odd ones.
"""

from __future__ import annotations

import torch
import torch.nn.functional as Fn
from torch import nn


class MirrorConv(nn.Module):
    """3x3 (or 1x1) convolution commuting with M; par_in / par_out: 0 (even) or 1 (odd) per
    input / output channel."""

    def __init__(self, par_in: tuple[int, ...], par_out: tuple[int, ...], k: int = 3):
        super().__init__()
        self.par_in, self.par_out, self.k = tuple(par_in), tuple(par_out), k
        c_in, c_out = len(par_in), len(par_out)
        self.p = nn.Parameter(torch.randn(c_out, c_in, k, k) * (2.0 / (c_in * k * k)) ** 0.5)
        self.bias = nn.Parameter(torch.zeros(c_out))
        same = torch.tensor(par_out)[:, None] == torch.tensor(par_in)[None, :]
        self.register_buffer("same", same.to(torch.float32)[:, :, None, None], persistent=False)
        self.register_buffer("even_out", (torch.tensor(par_out) == 0).to(torch.float32), persistent=False)

    def weight(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The tied kernel (c_out, c_in, k, k) (x is dimension 2) and the bias (odd outputs: 0)."""
        flip = self.p.flip(2)
        sym, anti = 0.5 * (self.p + flip), 0.5 * (self.p - flip)
        return self.same * sym + (1.0 - self.same) * anti, self.bias * self.even_out

    def forward(self, z: torch.Tensor, wb: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        w, b = self.weight() if wb is None else wb
        return Fn.conv2d(z, w, b, padding=self.k // 2)


def _act(z: torch.Tensor) -> torch.Tensor:
    """z sigmoid(|z|): an odd function, so it keeps both kinds of channel."""
    return z * torch.sigmoid(z.abs())


class GridNet(nn.Module):
    """Mirror-equivariant U-Net: (B, e_in + o_in, nx, ny) -> (B, e_out + o_out, nx, ny), even
    channels first in both. nx, ny must be multiples of 2^(len(widths) - 1)."""

    def __init__(self, e_in: int, o_in: int, e_out: int, o_out: int, widths: tuple[int, ...] = (8, 16, 32)):
        super().__init__()
        self.e_in, self.o_in, self.e_out, self.o_out = e_in, o_in, e_out, o_out
        self.widths = tuple(int(w) for w in widths)
        if any(w % 2 for w in self.widths):
            raise ValueError(f"widths must be even (half even, half odd channels), got {self.widths}")
        hidden = [(0,) * (w // 2) + (1,) * (w // 2) for w in self.widths]
        self.down = nn.ModuleList()
        par = (0,) * e_in + (1,) * o_in
        for h in hidden:
            self.down.append(nn.ModuleList([MirrorConv(par, h), MirrorConv(h, h)]))
            par = h
        self.up = nn.ModuleList()
        for h in reversed(hidden[:-1]):
            self.up.append(nn.ModuleList([MirrorConv(par + h, h), MirrorConv(h, h)]))
            par = h
        self.head = MirrorConv(par, (0,) * e_out + (1,) * o_out, k=1)
        self._frozen: list | None = None

    @property
    def multiple(self) -> int:
        return 2 ** (len(self.widths) - 1)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def freeze(self) -> None:
        """Precompute every tied kernel (inference: no re-tying per call)."""
        self._frozen = [tuple(t.detach() for t in m.weight()) for m in self.modules() if isinstance(m, MirrorConv)]

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        convs = iter(self._frozen) if self._frozen is not None and not torch.is_grad_enabled() else None

        def conv(m, t):
            return m(t, next(convs) if convs is not None else None)

        skips = []
        for k, (c1, c2) in enumerate(self.down):
            if k > 0:
                z = Fn.avg_pool2d(z, 2)
            z = _act(conv(c2, _act(conv(c1, z))))
            skips.append(z)
        skips.pop()
        for c1, c2 in self.up:
            z = torch.cat([Fn.interpolate(z, scale_factor=2, mode="nearest"), skips.pop()], 1)
            z = _act(conv(c2, _act(conv(c1, z))))
        return conv(self.head, z)

    def spec(self) -> dict:
        return {"type": "gridnet", "e_in": self.e_in, "o_in": self.o_in, "e_out": self.e_out, "o_out": self.o_out,
                "widths": list(self.widths), "parameters": self.n_parameters()}
