"""Dam break against the reference data (Koshizuka & Oka 1996, Martin & Moyce 1952), issue 2.

Runs `validation/dam_break.py`'s own setup at the bundled scene's resolution (L = 16 cells,
512 particles, ~2700 steps, a few seconds)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location("dam_break_validation",
                                               Path(__file__).parents[1] / "validation" / "dam_break.py")
dam_break = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dam_break)


@pytest.fixture(scope="module")
def fronts():
    return {b: dam_break.front_series(16, b, progress=False, T_end=3.05)[:2] for b in ("no_slip", "free_slip")}


def test_front_within_ten_percent_of_koshizuka_oka(fronts):
    ref = dam_break.load_reference()
    T, Z = fronts["no_slip"]
    assert Z[0] == pytest.approx(1.0)                       # the front starts at the column's face
    assert dam_break.max_deviation(T, Z, ref["koshizuka_oka_1996"]) <= 0.10   # measured 7.6%
    # and within 12% of both experiments (measured 9.5% and 11.3%)
    for k in ("martin_moyce_1952_a2.25in", "martin_moyce_1952_a1.125in"):
        assert dam_break.max_deviation(T, Z, ref[k]) <= 0.12, k


def test_front_advances_and_wall_friction_slows_it(fronts):
    T, Z = fronts["no_slip"]
    Tf, Zf = fronts["free_slip"]
    assert np.all(np.maximum.accumulate(Z) - Z < 0.1) and Z[-1] > 3.0  # the front does not recede; Z > 3 by T = 3
    late = T > 1.5
    # viscosity against the wall particles holds the front back (free slip: 17.9% ahead of K&O)
    assert np.all(np.interp(T[late], Tf, Zf) > Z[late])
