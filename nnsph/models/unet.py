"""Whole-field pressure-force network: a small fully convolutional U-Net (thesis 8.2).

The thesis's closing proposal (8.2, after Tompson et al. 2016): predict the entire force
field at once from whole-grid inputs, instead of each cell from its 3x3 neighbourhood.

Network: input channels (C, nx, ny) (`nnsph.grid.channels.CHANNELS`, divided by
``channel_divisors``) -> U-Net of ``levels`` levels (3x3 convolutions, SiLU, average-pool
down, transposed-convolution up, skip connections; ``width`` channels at the top, doubling per
level; default 3 levels of width 8, 121k parameters) -> 2 channels, the cell force / ``force_max``. Fully convolutional: zero padding is
"outside the grid" (zero pressure, solid, no particles), exactly the thesis's convention, and
grids of any size run (padded internally to a multiple of 2^levels, then cropped).

Exact zeros where the thesis model gives zero (4.3.1, 4.4.1): the prediction is multiplied by
the *active mask* A_c (1 where the 3x3 neighbourhood of the pressure grid holds a nonzero
value), in training and in simulation alike, so a fluid at zero pressure feels no force and the
network cannot invent forces far from the fluid.
"""

from __future__ import annotations

import torch
import torch.nn.functional as Fn
from torch import nn


class UNet(nn.Module):
    """Fully convolutional U-Net of ``levels`` levels: (B, c_in, nx, ny) -> (B, c_out, nx, ny)."""

    def __init__(self, c_in: int = 4, c_out: int = 2, width: int = 8, levels: int = 3):
        super().__init__()
        self.c_in, self.c_out, self.width, self.levels = int(c_in), int(c_out), int(width), int(levels)
        if min(self.c_in, self.c_out, self.width) < 1 or self.levels < 1:
            raise ValueError("c_in, c_out, width must be >= 1 and levels >= 1")
        w = [self.width * 2**k for k in range(self.levels + 1)]
        self.down = nn.ModuleList([self._block(self.c_in if k == 0 else w[k - 1], w[k]) for k in range(self.levels + 1)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(w[k + 1], w[k], 2, stride=2) for k in range(self.levels)])
        self.merge = nn.ModuleList([self._block(2 * w[k], w[k]) for k in range(self.levels)])
        self.head = nn.Conv2d(w[0], self.c_out, 1)
        nn.init.zeros_(self.head.weight)  # start as the zero-force model (cost 1 in RMS units), not at
        nn.init.zeros_(self.head.bias)    # random O(1) forces that training first has to unlearn

    @staticmethod
    def _block(a: int, b: int) -> nn.Sequential:
        return nn.Sequential(nn.Conv2d(a, b, 3, padding=1), nn.SiLU(), nn.Conv2d(b, b, 3, padding=1), nn.SiLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        nx, ny = x.shape[-2:]
        s = 2**self.levels
        px, py = (-nx) % s, (-ny) % s
        if px or py:
            x = Fn.pad(x, (0, py, 0, px))  # zeros: outside the grid is solid, empty, at zero pressure
        skips = []
        for k, block in enumerate(self.down):
            x = block(x if k == 0 else Fn.avg_pool2d(x, 2))
            skips.append(x)
        x = skips.pop()
        for k in reversed(range(self.levels)):
            x = self.merge[k](torch.cat([self.up[k](x), skips[k]], dim=1))
        return self.head(x)[..., :nx, :ny]

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def spec(self) -> dict:
        return {"type": "unet", "c_in": self.c_in, "c_out": self.c_out, "width": self.width, "levels": self.levels,
                "activation": "silu", "parameters": self.n_parameters()}


def active_mask(pressure: torch.Tensor) -> torch.Tensor:
    """1 where the 3x3 neighbourhood of the pressure grid (B, nx, ny) holds a nonzero value."""
    nz = (pressure != 0).to(pressure.dtype)[:, None]
    return (Fn.max_pool2d(nz, 3, stride=1, padding=1)[:, 0] > 0).to(pressure.dtype)
