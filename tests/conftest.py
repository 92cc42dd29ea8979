"""What several test modules share: the tiny scene, a tiny trained model, one Numba thread and
the tiny scene as a TOML file.

Helpers are imported (``from conftest import tiny_scene``); fixtures are found by name. A
module that wants one Numba thread for all its tests says
``pytestmark = pytest.mark.usefixtures("one_thread")``.
"""

from pathlib import Path

import numba
import pytest
import torch

from nnsph.scene.config import scene_from_dict, scene_to_toml

# A 24 x 24 dam break with an obstacle: ~100 fluid particles, fast to simulate and to learn.
TINY_SCENE = {"name": "tiny_dam", "domain": {"cells": [24, 24], "wall": 1},
              "fluid": [{"min": [15, 1], "max": [23, 13]}], "obstacle": [{"min": [8, 1], "max": [10, 4]}],
              "physics": {"sound_speed": 120.0}, "time": {"frames": 40}}


def tiny_scene(**physics):
    d = {**TINY_SCENE, "physics": {**TINY_SCENE["physics"], **physics}}
    return scene_from_dict(d)


def build_tiny_model(root: Path, frames: int = 25, epochs: int = 15) -> Path:
    """Generate a small dataset from the tiny scene and train a thesis-architecture network on
    it (a few seconds); returns the model folder."""
    from nnsph.data.generate import GenerateConfig, Source, generate
    from nnsph.train.mlp import TrainConfig, train

    root.mkdir(parents=True, exist_ok=True)
    (root / "tiny.toml").write_text(scene_to_toml(tiny_scene()))
    cfg = GenerateConfig(source=[Source(scene=str(root / "tiny.toml"))], frames=frames)
    generate(cfg, root / "ds", workers=0, progress=False)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny matmuls: one thread is faster on a shared machine
    try:
        train(root / "ds", root / "model", TrainConfig(epochs=epochs, batch_size=64, seed=0),
              show_progress=False, tensorboard=False)
    finally:
        torch.set_num_threads(threads)
    return root / "model"


@pytest.fixture(scope="module")
def one_thread():
    """One Numba thread for a module's tests: ~100 particles gain nothing from a second thread,
    and on a busy 2-core machine every parallel region would wait for it."""
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    """The tiny scene as a TOML file."""
    path = tmp_path_factory.mktemp("scene") / "tiny.toml"
    path.write_text(scene_to_toml(tiny_scene()))
    return path
