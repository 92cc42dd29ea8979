"""The whole-field neural pressure force (thesis 8.2): the U-Net of `nnsph.models.unet` in the time step.

A `PressureModel` like `nnsph.pressure.mlp.NeuralPressure`, so `nnsph simulate / evaluate /
bench --model DIR` drive it unchanged. Per step, for the fluid in the simulation's order:

1. density grid and pseudo-pressure grid, as the per-cell model (`GridWorkspace`, thesis 4.1);
2. the particle weight grid (reverse-bilinear weight sum) and the input channels of
   `nnsph.grid.channels.CHANNELS` ("feature_vector" in the timing table);
3. one forward pass of the U-Net on the whole grid, times the active mask (exact zeros where
   the 3x3 pressure neighbourhood is all zero, as the per-cell model's skipped cells), times
   force_max ("prediction");
4. bilinear interpolation of the cell forces to the particles (thesis 4.4).

The torch forward pass allocates its activations each call (eager mode); the grid buffers and
the input tensor are allocated once.
"""

from __future__ import annotations

import numpy as np
import torch

from nnsph.grid.channels import CHANNELS, input_channels
from nnsph.grid.features import GridWorkspace, flag_grid
from nnsph.grid.transfer import grid_to_particles, particles_to_grid
from nnsph.models.modelfile import LoadedModel, ModelSpecError, check_spec
from nnsph.models.unet import active_mask
from nnsph.pressure.mlp import GridModel, stiffness_notes
from nnsph.scene.config import Scene
from nnsph.sph.kernel import SUPPORT
from nnsph.sph.params import SPHParams
from nnsph.util.timers import OFF


def check_unet_for_scene(meta: dict, scene: Scene, P: SPHParams) -> list[str]:
    """Raise `ModelSpecError` unless the U-Net's spec fits `scene` (any grid size fits); notes."""
    check_spec(meta, {"cell_size": scene.dx, "kernel": "cubic_spline", "support": SUPPORT * scene.h,
                      "rest_density": P.rho0, "gamma": P.gamma, "feature_order": list(CHANNELS)})
    notes = stiffness_notes(meta["feature_spec"], P)
    trained = meta.get("training", {}).get("grid_shape")
    if trained and list(trained) != list(scene.shape):
        notes.append(f"grid {scene.shape[0]} x {scene.shape[1]}, trained on {trained[0]} x {trained[1]}")
    return notes


class UNetPressure(GridModel):
    """Neural `PressureModel` with the whole-field U-Net (see the module docstring)."""

    name = "unet"

    def __init__(self, scene: Scene, P: SPHParams, model: LoadedModel):
        if getattr(model.net, "c_in", None) != len(CHANNELS):
            raise ModelSpecError([("architecture", model.meta.get("architecture"), f"U-Net with {len(CHANNELS)} "
                                                                                   "input channels")])
        self._setup(scene, P, model, check_unet_for_scene(model.meta, scene, P))
        self.ws = GridWorkspace(scene.shape, scene.dx, scene.h)
        self.inp = torch.zeros((1, len(CHANNELS), *scene.shape), dtype=torch.float32)
        self.flags = flag_grid(scene.solid_mask())
        self.div = model.input_divisors[None, :, None, None]
        self.weight = np.zeros(scene.shape)
        self.ones = np.ones(0)

    def cell_forces(self, inputs: torch.Tensor) -> np.ndarray:
        """Masked cell forces (nx, ny, 2) [force] for input channels (1, C, nx, ny) (physical units)."""
        with torch.inference_mode():
            mask = active_mask(inputs[:, 0])
            out = self.model.net(inputs / self.div) * mask[:, None]
        self.n_active = int(mask.sum())
        self.n_active_total += self.n_active
        self.calls += 1
        f = self.ws.f_grid
        f[...] = np.moveaxis(out[0].numpy(), 0, -1)
        f *= self.force_max
        return f

    def __call__(self, x, v, P, out, nbrs=None, timers=OFF):
        ws, t = self.ws, timers
        p_grid = self.pseudo_pressure_grid(x, t, out.rho, out.p)
        with t.section("feature_vector"):
            if self.ones.shape[0] != x.shape[0]:
                self.ones = np.ones(x.shape[0])
            particles_to_grid(x, self.ones, self.dx, self.weight, ws.scratch)
            input_channels(p_grid, self.flags, ws.rho_grid, self.rho0, self.weight, out=self.inp[0].numpy())
        with t.section("prediction"):
            f_grid = self.cell_forces(self.inp)
        with t.section("interpolation"):
            grid_to_particles(f_grid, self.dx, x, out.f)


def untrained_unet(scene: Scene, P: SPHParams, width: int = 8, levels: int = 3) -> UNetPressure:
    """A `UNetPressure` with an untrained U-Net of the default architecture (`CNNConfig`'s width
    and levels; its zeroed head predicts zero forces) fitted to `scene`: the cost of the
    whole-field model's step without a trained model file."""
    from pathlib import Path

    from nnsph.models.unet import UNet

    spec = {"cell_size": scene.dx, "kernel": "cubic_spline", "support": SUPPORT * scene.h, "rest_density": P.rho0,
            "gamma": P.gamma, "feature_order": list(CHANNELS), "p0": P.B}
    net = UNet(len(CHANNELS), 2, width, levels).eval().requires_grad_(False)
    meta = {"architecture": net.spec(), "feature_spec": spec}
    model = LoadedModel(net=net, meta=meta, path=Path("<untrained U-Net>"), kind="unet",
                        input_divisors=torch.ones(len(CHANNELS)), force_max=1.0)
    return UNetPressure(scene, P, model)
