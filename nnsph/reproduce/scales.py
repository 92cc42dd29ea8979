"""What `nnsph reproduce` runs: the models, the test scenes and the scales."""

from __future__ import annotations

from dataclasses import dataclass

MODELS = ("model1", "model2", "model3")  # the thesis's per-cell models (chapter 5)
CNN = "cnn"  # the whole-field U-Net (thesis 8.2) beside them
ALL_MODELS = MODELS + (CNN,)
SCENES = ("falling_fluid", "resting_fluid", "dam_break")
STRIP_EVERY = {"falling_fluid": 20, "resting_fluid": 40, "dam_break": 40}  # thesis Figures 5.3-5.16


@dataclass(frozen=True)
class Scale:
    name: str
    data_frames: int | None  # None: the scenes' own 300 frames
    epochs: int
    eval_frames: int | None
    bench_steps: int | None  # None: the whole dam-break run, as Table 6.1
    video: bool
    cnn_epochs: int = 12


SCALES = {
    "full": Scale("full", None, 300, None, None, True, 30),
    # the thesis's data and scenes, 100 epochs: the thesis's cost curves level off by ~150 epochs
    "standard": Scale("standard", None, 100, None, None, True, 12),
    "quick": Scale("quick", 24, 4, 60, 50, False, 1),
}
