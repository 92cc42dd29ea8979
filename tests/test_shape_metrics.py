"""The shape, energy and health metrics on constructed runs with known values."""

from __future__ import annotations

import numpy as np
import pytest
from test_metrics import lattice, traj_of

from nnsph.eval import (
    clamped_fraction,
    com_distance,
    energy_mse,
    evaluate_pair,
    first_nonfinite,
    front_error_mean,
    front_position,
    late_profile,
    late_speed,
    lb_kinetic_energy,
    mass_profile,
    nn_distance_quantile,
    run_status,
    sinkhorn,
    sinkhorn_divergence,
)

GRID = (40, 24)


def pool() -> np.ndarray:
    """A level pool: 32 columns x 8 rows, 256 particles at cell centres from (1, 1)."""
    return lattice(32, 8, origin=(1.5, 1.5))


def face() -> np.ndarray:
    """The same 256 particles as a standing face: 16 columns x 16 rows against the left wall."""
    return lattice(16, 16, origin=(1.5, 1.5))


def test_standing_face_against_level_pool_has_known_profile_distances():
    # pool: 8 per column over 32 columns; face: 16 per column over the first 16. Half of the
    # mass is misplaced along x (and along y: 32 per row over 8 rows against 16 over 16): 0.5
    ref = traj_of(np.repeat(pool()[None], 10, 0))
    model = traj_of(np.concatenate([np.repeat(pool()[None], 8, 0), np.repeat(face()[None], 2, 0)]))
    for axis, n in ((0, GRID[0]), (1, GRID[1])):
        # the last 20% of 10 frames is the last 2, where the model stands as a face
        assert late_profile(ref, model, axis, 1.0, n) == pytest.approx(0.5)
        assert late_profile(ref, model, axis, 1.0, n) > 0.1
        # frame by frame: misplaced in 2 of 10 frames
        assert mass_profile(ref, model, axis, 1.0, n) == pytest.approx(0.1)
    assert late_profile(ref, ref, 0, 1.0, GRID[0]) == 0.0 and mass_profile(ref, ref, 1, 1.0, GRID[1]) == 0.0


def test_sloshing_out_of_phase_is_misplaced_frame_by_frame_but_not_settled():
    # a pool swaying 2 cells left and right, the model half a period behind: same settled shape
    left, right = pool(), pool() + [2.0, 0.0]
    ref, model = traj_of(np.stack([left, right] * 5)), traj_of(np.stack([right, left] * 5))
    assert late_profile(ref, model, 0, 1.0, GRID[0]) == pytest.approx(0.0, abs=1e-12)
    # per frame: 2 columns of 8 at each end misplaced, 32 of 256 particles, half of it counted
    assert mass_profile(ref, model, 0, 1.0, GRID[0]) == pytest.approx(16 / 256)
    assert mass_profile(ref, model, 1, 1.0, GRID[1]) == 0.0  # rows keep their counts


def test_profiles_are_in_cells_of_the_scene():
    # scaled to cell size 2: the same answer
    ref = traj_of(np.repeat(2 * pool()[None], 5, 0))
    model = traj_of(np.repeat(2 * face()[None], 5, 0))
    assert late_profile(ref, model, 0, 2.0, GRID[0]) == pytest.approx(0.5)


def test_com_distance_of_a_shifted_copy():
    pts = lattice(10, 10)
    ref = traj_of(np.repeat(pts[None], 6, 0))
    moved = ref.positions + [0.3, 0.4]
    moved[:3] = ref.positions[:3]  # shifted in the last 3 of 6 frames only
    assert com_distance(ref, traj_of(moved), 1.0) == pytest.approx(0.25)
    # in cells: a length-unit shift of 0.5 on a grid of cell size 0.5 is one cell
    ref2, model2 = traj_of(0.5 * ref.positions), traj_of(0.5 * ref.positions + [0.0, 0.5])
    assert com_distance(ref2, model2, 0.5) == pytest.approx(1.0)


def test_lagrangebench_energy_at_its_stride():
    pts = lattice(4, 5)  # 20 particles
    n = 25
    still = np.repeat(pts[None], n, 0)
    moving = pts[None] + np.arange(n)[:, None, None] * np.array([0.1, 0.0])  # 0.1 cells per frame
    ref, model = traj_of(still), traj_of(moving)
    e = lb_kinetic_energy(model, 1.0)
    # frames 0, 10, 20 (each with a next frame); v = 0.1 cells per 1/30 s = 3 cells/s
    assert len(e) == 3 and e == pytest.approx(20 * 9.0)
    assert energy_mse(ref, model, 1.0) == pytest.approx(180.0**2)
    # motion only between frames 5 and 6: between LagrangeBench's frames, invisible to it
    jump = still.copy()
    jump[6:] += [0.1, 0.0]
    assert energy_mse(ref, traj_of(jump), 1.0) == 0.0


def test_sinkhorn_divergence_of_a_translation_is_the_squared_shift():
    """For a squared-distance cost, translating a cloud by s adds |s|^2 to every coupling's
    cost, so the debiased divergence is exactly |s|^2 [cells^2]."""
    pts = lattice(12, 10, origin=(3.5, 2.5))
    assert sinkhorn_divergence(pts, pts) == pytest.approx(0.0, abs=1e-9)
    assert sinkhorn_divergence(pts, pts + [0.3, 0.4]) == pytest.approx(0.25, rel=1e-3)
    assert sinkhorn_divergence(pts, pts + [3.0, 0.0]) == pytest.approx(9.0, rel=1e-3)
    # LagrangeBench's frames of a 25-frame rollout: 0, 10, 20; shifted at frame 10 only
    ref = traj_of(np.repeat(pts[None], 25, 0))
    moved = ref.positions.copy()
    moved[10] += [0.3, 0.4]
    assert sinkhorn(ref, traj_of(moved), 1.0) == pytest.approx(0.25 / 3, rel=1e-3)
    moved[5] += [5.0, 0.0]  # not a Sinkhorn frame
    assert sinkhorn(ref, traj_of(moved), 1.0) == pytest.approx(0.25 / 3, rel=1e-3)
    # lengths in cells: the same clouds on a grid of cell size 2 read 1/4
    assert sinkhorn(traj_of(2 * ref.positions), traj_of(2 * moved), 2.0) == pytest.approx(0.25 / 3, rel=1e-3)


def test_front_error_mean_is_the_time_mean_over_the_initial_width():
    block = lattice(10, 4)  # width L0 = 10 cells
    ref = traj_of(np.stack([block + [k, 0.0] for k in range(11)]))
    model = traj_of(np.stack([block + [2 * k, 0.0] for k in range(11)]))
    # |front difference| = k cells at frame k: mean 5 cells over frames 0..10, / L0
    assert front_error_mean(front_position(ref, 1.0), front_position(model, 1.0)) == pytest.approx(0.5)


def test_clamped_fraction_counts_clamps_per_fluid_particle_step():
    kinds = np.array([0] * 10 + [1] * 5, np.int8)
    pts = lattice(5, 3)
    tr = traj_of(pts[None], kinds=kinds, attrs={"n_clipped": 50, "steps": 100})
    assert clamped_fraction(tr) == pytest.approx(0.05)  # boundary particles do not count
    assert np.isnan(clamped_fraction(traj_of(pts[None])))  # not recorded


def test_nn_distance_quantile_sees_clumping():
    pts = lattice(10, 10)
    assert nn_distance_quantile(traj_of(pts[None]), 1.0) == pytest.approx(1.0)
    # 5 particles moved to 0.2 cells from their right neighbour: 10 of 100 at 0.2 cells
    clumped = pts.copy()
    movers = np.flatnonzero((pts[:, 1] == 4.5) & (np.round(pts[:, 0] - 0.5) % 2 == 0))  # every other column
    clumped[movers, 0] += 0.8
    assert nn_distance_quantile(traj_of(clumped[None]), 1.0) == pytest.approx(0.2)
    # pooled over frames, in cells
    both = traj_of(2 * np.stack([pts, pts]))
    assert nn_distance_quantile(both, 2.0) == pytest.approx(1.0)


def test_late_speed_is_the_last_fifth_in_cells():
    pts = lattice(3, 3)
    v = np.zeros((10, 9, 2))
    v[:, :, 1] = np.arange(10)[:, None]  # speed k at frame k; the last 2 frames: 8, 9
    tr = traj_of(np.repeat(pts[None], 10, 0), velocities=v)
    assert late_speed(tr, 1.0) == pytest.approx(8.5)
    assert late_speed(tr, 2.0) == pytest.approx(4.25)


def test_a_non_finite_stored_value_fails_the_run_and_names_field_and_frame():
    pts = lattice(4, 4)
    tr = traj_of(np.repeat(pts[None], 6, 0), velocities=np.zeros((6, 16, 2)), attrs={"status": "ok"})
    assert first_nonfinite(tr) is None and run_status(tr) == "ok"
    tr.pressure_forces[4, 2, 0] = np.nan
    tr.velocities[3, 1, 1] = np.inf
    tr.positions[5, 0, 0] = np.nan
    assert first_nonfinite(tr) == ("velocities", 3)
    assert run_status(tr).startswith("non-finite velocities at frame 3")
    stopped = traj_of(tr.positions, attrs={"status": "interrupted"})
    assert run_status(stopped) == "interrupted"  # the recorded status comes first
    # frozen particles with NaN forces look perfect to every metric: they must not be rated
    ref = traj_of(np.repeat(pts[None], 6, 0))
    frozen = traj_of(np.repeat(pts[None], 6, 0), velocities=np.zeros((6, 16, 2)))
    frozen.pressure_forces[1:] = np.nan
    report = evaluate_pair(ref, frozen, 1000.0, 1.0, 1.0, solid=np.zeros(GRID, bool), cell_size=1.0)
    assert report["model"]["status"].startswith("non-finite pressure_forces at frame 1")
    assert report["model"]["density_error_mean"] is None and report["mse20"] is None
    assert report["late_profile_x"] is None and report["reference"]["density_error_mean"] is not None
