"""Numeric rollout regressions of the bundled models: a 30-frame dam break (1 s) of each, pinned.

The pins are this code's own results (`experiments/resave_bundled_models.py` keeps the weights
bit-identical), so a change to a model file, its loading or the step it runs in moves them. The
tolerance (5e-3 cells on the centre of mass and the mean displacement) is a fifth of what a 1%
scaling of every weight moves them (measured: 0.025 / 0.015 cells for thesis model 3, 0.48 / 0.53
for gridsim), which the second test checks.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import nnsph
from nnsph.factory import build_solver
from nnsph.models.modelfile import bundled_model_path
from nnsph.run import simulate

# (centre of mass x, y at frame 29 [cells], mean |x_29 - x_0| [cells])
PINNED = {"thesis": (54.03992554609522, 14.133179554865222, 3.9073657841954526),
          "gridsim": (52.9011558082596, 14.579379969250706, 4.656906179436051)}
TOLERANCE = 5e-3


def rollout(spec: str) -> np.ndarray:
    scene = nnsph.load_scene("dam_break")
    res = simulate(scene, build_solver(scene, spec), frames=30, progress=False, threads=1)
    assert res.ok, res.status
    x = res.trajectory.positions[:, res.trajectory.fluid]
    return np.array([x[-1, :, 0].mean(), x[-1, :, 1].mean(), np.abs(x[-1] - x[0]).sum(1).mean()])


@pytest.mark.parametrize("name", sorted(PINNED))
def test_bundled_model_rollout_is_pinned(name):
    np.testing.assert_allclose(rollout(name), PINNED[name], atol=TOLERANCE, rtol=0)


@pytest.mark.parametrize("name", sorted(PINNED))
def test_a_one_percent_weight_change_breaks_the_pin(name, tmp_path):
    payload = torch.load(bundled_model_path(name), weights_only=True)
    for t in payload["state_dict"].values():
        t.mul_(1.01)
    torch.save(payload, tmp_path / "model.pt")
    assert np.abs(rollout(str(tmp_path)) - PINNED[name]).max() > 3 * TOLERANCE
