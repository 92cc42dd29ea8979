"""Mirror-equivariant U-Net of the learned grid simulator (`nnsph.gridsim`).

Fields on a grid (B, C, nx, ny) are of two kinds under the left-right mirror M (x -> -x,
index i -> nx - 1 - i): *even* channels (volume fraction, y-velocities, flags) map to their
flipped copy, *odd* channels (x-velocities) to minus their flipped copy. Every layer maps
(even, odd) channels to (even, odd) channels and commutes with M by construction (weight
tying, no averaging at inference), so f(M z) = M f(z) to round-off:

- 3x3 convolution: kernels between channels of the same kind are mirror-symmetric in x,
  W(-k) = W(k); kernels between kinds are antisymmetric, W(-k) = -W(k). Free parameters P
  give W = (P + flip_x P) / 2 or (P - flip_x P) / 2. Odd channels get no bias.
- Non-linearity: SiLU on even channels; the odd function z sigmoid(|z|) on odd ones.
- 2 x 2 average pooling and nearest up-sampling commute with M on grids whose width is a
  multiple of 2^(levels - 1) (the caller's windows are); skip connections concatenate kinds.
- Zero padding is mirror-symmetric.

Half of each level's channels are even, half odd; default widths (8, 16, 32). Output
channels: ``n_even`` even then ``n_odd`` odd.
"""

from __future__ import annotations

import torch
import torch.nn.functional as Fn
from torch import nn


class MirrorConv(nn.Module):
    """3x3 (or 1x1) convolution (even_in, odd_in) -> (even_out, odd_out) commuting with M."""

    def __init__(self, e_in: int, o_in: int, e_out: int, o_out: int, k: int = 3):
        super().__init__()
        self.e_in, self.o_in, self.e_out, self.o_out, self.k = e_in, o_in, e_out, o_out, k
        c_in, c_out = e_in + o_in, e_out + o_out
        self.p = nn.Parameter(torch.randn(c_out, c_in, k, k) * (2.0 / (c_in * k * k)) ** 0.5)
        self.bias = nn.Parameter(torch.zeros(e_out))

    def weight(self) -> torch.Tensor:
        """The tied kernel (c_out, c_in, k, k); x is dimension 2."""
        flip = self.p.flip(2)
        sym, anti = 0.5 * (self.p + flip), 0.5 * (self.p - flip)
        same = torch.zeros(self.e_out + self.o_out, self.e_in + self.o_in, 1, 1, dtype=self.p.dtype)
        same[:self.e_out, :self.e_in] = 1.0
        same[self.e_out:, self.e_in:] = 1.0
        return same * sym + (1.0 - same) * anti

    def forward(self, z: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
        w = self.weight() if w is None else w
        b = torch.cat([self.bias, torch.zeros(self.o_out, dtype=self.bias.dtype)])
        return Fn.conv2d(z, w, b, padding=self.k // 2)


def _act(z: torch.Tensor, n_even: int) -> torch.Tensor:
    e, o = z[:, :n_even], z[:, n_even:]
    return torch.cat([Fn.silu(e), o * torch.sigmoid(o.abs())], dim=1)


def _cat(a: torch.Tensor, ea: int, b: torch.Tensor, eb: int) -> torch.Tensor:
    """Concatenate two (even, odd) fields keeping all even channels first."""
    return torch.cat([a[:, :ea], b[:, :eb], a[:, ea:], b[:, eb:]], dim=1)


class GridNet(nn.Module):
    """Mirror-equivariant U-Net: (B, e_in + o_in, nx, ny) -> (B, e_out + o_out, nx, ny).
    nx, ny must be multiples of 2^(len(widths) - 1)."""

    def __init__(self, e_in: int, o_in: int, e_out: int, o_out: int, widths: tuple[int, ...] = (8, 16, 32)):
        super().__init__()
        self.e_in, self.o_in, self.e_out, self.o_out = e_in, o_in, e_out, o_out
        self.widths = tuple(int(w) for w in widths)
        if any(w % 2 for w in self.widths):
            raise ValueError(f"widths must be even (half even, half odd channels), got {self.widths}")
        h = [w // 2 for w in self.widths]
        self.down = nn.ModuleList()
        e, o = e_in, o_in
        for k in h:
            self.down.append(nn.ModuleList([MirrorConv(e, o, k, k), MirrorConv(k, k, k, k)]))
            e = o = k
        self.up = nn.ModuleList()
        for k in reversed(h[:-1]):
            self.up.append(nn.ModuleList([MirrorConv(e + k, o + k, k, k), MirrorConv(k, k, k, k)]))
            e = o = k
        self.head = MirrorConv(e, o, e_out, o_out, k=1)
        self._frozen: list[torch.Tensor] | None = None

    @property
    def multiple(self) -> int:
        return 2 ** (len(self.widths) - 1)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def freeze(self) -> None:
        """Precompute every tied kernel (inference: no re-tying per call)."""
        self._frozen = [m.weight().detach() for m in self.modules() if isinstance(m, MirrorConv)]

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        convs = iter(self._frozen) if self._frozen is not None and not torch.is_grad_enabled() else None

        def conv(m, t):
            return m(t, next(convs) if convs is not None else None)

        skips = []
        for k, (c1, c2) in enumerate(self.down):
            if k > 0:
                z = Fn.avg_pool2d(z, 2)
            n = c1.e_out
            z = _act(conv(c2, _act(conv(c1, z), n)), n)
            skips.append((z, n))
        skips.pop()
        for c1, c2 in self.up:
            s, ns = skips.pop()
            z = Fn.interpolate(z, scale_factor=2, mode="nearest")
            z = _cat(z, z.shape[1] // 2, s, ns)
            n = c1.e_out
            z = _act(conv(c2, _act(conv(c1, z), n)), n)
        return conv(self.head, z)

    def spec(self) -> dict:
        return {"type": "gridnet", "e_in": self.e_in, "o_in": self.o_in, "e_out": self.e_out, "o_out": self.o_out,
                "widths": list(self.widths), "parameters": self.n_parameters()}
