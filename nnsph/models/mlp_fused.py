"""Fast CPU forward pass of the small pressure-force MLP (thesis 4.2: 18 -> 20 -> 20 -> 20 -> 2, tanh).

Two interchangeable backends with the same call, `forward(x, out)`: x float32 [m, n_in] raw
(un-normalised) features, out float32 [m, n_out] network output in normalised units. The input
normalisation (features / divisors, thesis 4.3.1) is folded into the first layer's weights,
so callers pass features as computed.

- `FusedMLP` (default): one Numba kernel for all layers. Rows are processed in blocks of
  `BLOCK` with activations stored feature-major ([width, BLOCK]), so every multiply-add loop
  runs over contiguous rows and vectorises; the block stays in L1 across layers. tanh is a
  rational approximation (Eigen's float tanh, |error| < 4e-7) because libm tanh and exp do not
  vectorise without SVML (5x slower here). float32 like the torch weights.
- `TorchMLP`: `torch.addmm` / `torch.tanh` with `out=` into preallocated activations.

Numba is the default because it is the faster of the two at every row count on one thread
(`python benchmarks/neural.py`; figures with their host in docs/benchmarks.md). Both agree with
`MLP.forward` to < 1e-6.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from numba import njit, prange

from nnsph.models.mlp import MLP

BLOCK = 128  # rows per block: a multiple of the vector loop's 32-row stride, 2 x 10 KiB activations
VEC = 32  # rows per stride of the vectorised loops (8 lanes x 4 interleaved); a short block is rounded up to it
_F = np.float32
_CLAMP = _F(7.90531110763549805)  # tanh(x) rounds to +-1 in float32 beyond this
# numerator (odd) and denominator (even) coefficients of Eigen's generic_fast_tanh_float
A1, A3, A5, A7, A9, A11, A13 = map(_F, (4.89352455891786e-03, 6.37261928875436e-04, 1.48572235717979e-05,
                                        5.12229709037114e-08, -8.60467152213735e-11, 2.00018790482477e-13,
                                        -2.76076847742355e-16))
B0, B2, B4, B6 = map(_F, (4.89352518554385e-03, 2.26843463243900e-03, 1.18534705686654e-04, 1.19825839466702e-06))


@njit(inline="always", fastmath=True, error_model="numpy", cache=True)
def tanh32(x):
    """tanh by a [13/6] rational approximation on [-7.9, 7.9] in float32 (vectorisable)."""
    x = min(max(x, -_CLAMP), _CLAMP)
    x2 = x * x
    p = ((((((A13 * x2 + A11) * x2 + A9) * x2 + A7) * x2 + A5) * x2 + A3) * x2 + A1) * x
    q = ((B6 * x2 + B4) * x2 + B2) * x2 + B0
    return p / q


# error_model="numpy": IEEE division; Python's ZeroDivisionError check keeps tanh's p / q scalar (5x slower)
@njit(parallel=True, fastmath=True, error_model="numpy", cache=True)
def _forward(x, W, b, sizes, out, scratch):
    """out [m, sizes[-1]] = MLP(x [m, sizes[0]]); W [L, w, w] (layer l: W[l, k, o] for input k,
    output o), b [L, w]; scratch [nchunks, 2, w, BLOCK], one chunk of row blocks per thread.

    The layer loops run over the block's rows rounded up to a multiple of VEC (a short last
    block computes a few stale rows that are never written out): the vector loops then never
    fall into their scalar remainder, which is faster and makes a row's result independent of
    its position (bit for bit). Rounding to VEC rather than to the whole block saved 8-13% at
    300-450 rows (the thesis dam break), none at 5000.
    """
    m = x.shape[0]
    n_layers = sizes.shape[0] - 1
    nchunks, _, _, br = scratch.shape
    nblk = (m + br - 1) // br
    for t in prange(nchunks):
        for blk in range(t * nblk // nchunks, (t + 1) * nblk // nchunks):
            r0 = blk * br
            nr = min(br, m - r0)
            nv = min(br, (nr + VEC - 1) // VEC * VEC)  # rows computed: nr rounded up to whole vector strides
            ha = scratch[t, 0]
            hb = scratch[t, 1]
            for k in range(sizes[0]):
                for r in range(nr):
                    ha[k, r] = x[r0 + r, k]
            for layer in range(n_layers):
                nin = sizes[layer]
                k4 = nin - nin % 4
                for o in range(sizes[layer + 1]):
                    acc = hb[o]
                    bo = b[layer, o]
                    for r in range(nv):
                        acc[r] = bo
                    # four inputs per pass: 4 FMAs per accumulator load/store instead of 1
                    for k in range(0, k4, 4):
                        w0 = W[layer, k, o]
                        w1 = W[layer, k + 1, o]
                        w2 = W[layer, k + 2, o]
                        w3 = W[layer, k + 3, o]
                        h0 = ha[k]
                        h1 = ha[k + 1]
                        h2 = ha[k + 2]
                        h3 = ha[k + 3]
                        for r in range(nv):
                            acc[r] += w0 * h0[r] + w1 * h1[r] + w2 * h2[r] + w3 * h3[r]
                    for k in range(k4, nin):
                        w = W[layer, k, o]
                        hk = ha[k]
                        for r in range(nv):
                            acc[r] += w * hk[r]
                    if layer < n_layers - 1:
                        for r in range(nv):
                            acc[r] = tanh32(acc[r])
                ha, hb = hb, ha
            for o in range(sizes[n_layers]):
                for r in range(nr):
                    out[r0 + r, o] = ha[o, r]


def folded_layers(net: MLP, input_divisors) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(W [n_out, n_in], b [n_out])] float64 per layer, the first divided by the input divisors [n_in]."""
    layers = [(lin.weight.detach().double().numpy().copy(), lin.bias.detach().double().numpy().copy())
              for lin in net.linears]
    if input_divisors is not None:
        layers[0][0][:] /= np.asarray(input_divisors, dtype=np.float64)[None, :]
    return layers


class FusedMLP:
    """Numba forward pass of `net` (weights copied once); `forward(x, out)` allocates nothing."""

    backend = "numba"

    def __init__(self, net: MLP, input_divisors=None):
        layers = folded_layers(net, input_divisors)
        self.sizes = np.array(net.sizes, dtype=np.int64)
        w = int(self.sizes.max())
        self.W = np.zeros((len(layers), w, w), dtype=_F)
        self.b = np.zeros((len(layers), w), dtype=_F)
        for k, (W, b) in enumerate(layers):
            self.W[k, : W.shape[1], : W.shape[0]] = W.T
            self.b[k, : b.shape[0]] = b
        # one chunk per possible thread, so any numba.set_num_threads later still has scratch
        self.scratch = np.zeros((numba.config.NUMBA_NUM_THREADS, 2, w, BLOCK), dtype=_F)

    def forward(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """x float32 [m, n_in] (C-contiguous) -> out float32 [m, n_out]; returns out."""
        _forward(x, self.W, self.b, self.sizes, out, self.scratch)
        return out


class TorchMLP:
    """Torch forward pass with preallocated activations for up to `max_rows` rows."""

    backend = "torch"

    def __init__(self, net: MLP, input_divisors=None, max_rows: int = 0):
        layers = folded_layers(net, input_divisors)
        self.sizes = np.array(net.sizes, dtype=np.int64)
        self.Wt = [torch.from_numpy(W.T.astype(_F)) for W, _ in layers]  # [n_in, n_out] for addmm
        self.b = [torch.from_numpy(b.astype(_F)) for _, b in layers]
        self.max_rows = -1
        self._reserve(max_rows)

    def _reserve(self, rows: int) -> None:
        """Grow the activation buffers to `rows` rows (only when a call needs more)."""
        if rows > self.max_rows:
            self.hidden = [torch.empty(rows, int(s)) for s in self.sizes[1:-1]]
            self.max_rows = rows

    def forward(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """x float32 [m, n_in] -> out float32 [m, n_out]; returns out."""
        m = x.shape[0]
        self._reserve(m)
        h = torch.from_numpy(x)
        o = torch.from_numpy(out)
        with torch.inference_mode():
            for k in range(len(self.Wt) - 1):
                a = self.hidden[k][:m]
                torch.addmm(self.b[k], h, self.Wt[k], out=a)
                torch.tanh(a, out=a)
                h = a
            torch.addmm(self.b[-1], h, self.Wt[-1], out=o)
        return out


BACKENDS = ("numba", "torch")


def make_forward(net: MLP, input_divisors=None, backend: str = "numba", max_rows: int = 0):
    """The forward pass of `net` by `backend` ("numba" or "torch"); max_rows presizes torch's buffers."""
    if backend == "numba":
        return FusedMLP(net, input_divisors)
    if backend == "torch":
        return TorchMLP(net, input_divisors, max_rows)
    raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
