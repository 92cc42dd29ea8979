"""Metrics on hand-made trajectories with known answers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nnsph.eval import (
    PAIR_METRICS,
    RUN_METRICS,
    chamfer,
    chamfer_distance,
    density_error,
    ejected_fraction,
    escaped,
    evaluate_pair,
    front_deviation,
    front_position,
    impact_frame,
    in_solids,
    kinetic_energy,
    mse20,
    rest_speed,
    sph_density,
    volume_error,
)
from nnsph.io import Trajectory, solid_mask_from_attrs
from nnsph.sph.kernel import W_np

RHO0 = 1000.0
H = 1.0


def traj_of(positions, velocities=None, kinds=None, attrs=None) -> Trajectory:
    positions = np.asarray(positions, dtype=np.float64)
    n_frames, n = positions.shape[:2]
    zeros2 = np.zeros_like(positions)
    return Trajectory(
        positions=positions,
        velocities=zeros2 if velocities is None else velocities,
        pressure_forces=zeros2,
        densities=np.full((n_frames, n), RHO0),
        pressures=np.zeros((n_frames, n)),
        times=np.arange(n_frames) / 30.0,
        kinds=np.zeros(n, np.int8) if kinds is None else kinds,
        scene="",
        nnsph_version="test",
        attrs=attrs or {},
    )


def lattice(nx: int, ny: int, spacing: float = 1.0, origin=(0.5, 0.5)) -> np.ndarray:
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return np.stack([origin[0] + i.ravel() * spacing, origin[1] + j.ravel() * spacing], axis=1)


def walled_block(n: int = 8, layers: int = 3, spacing: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A fluid lattice block inside `layers` rings of boundary particles on the same lattice,
    so every fluid particle has a complete kernel neighbourhood."""
    pts = lattice(n + 2 * layers, n + 2 * layers, spacing, origin=(0.0, 0.0))
    idx = np.round(pts / spacing).astype(int)
    inner = np.all((idx >= layers) & (idx < n + layers), axis=1)
    kinds = np.where(inner, 0, 1).astype(np.int8)
    return pts, kinds


def lattice_sum(spacing: float) -> float:
    k = np.arange(-4, 5) * spacing
    X, Y = np.meshgrid(k, k)
    return float(W_np(np.hypot(X, Y), H).sum())


def test_sph_density_matches_brute_force():
    rng = np.random.default_rng(1)
    x = rng.random((600, 2)) * 15
    m = 0.5 + rng.random(600)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.testing.assert_allclose(sph_density(x, m, H), (W_np(d, H) * m[None]).sum(axis=1), rtol=1e-12)


def test_calibrated_lattice_has_no_density_error():
    pts, kinds = walled_block()
    mass = RHO0 / lattice_sum(1.0)
    traj = traj_of(np.stack([pts, pts]), kinds=kinds)
    err_mean, err_max = density_error(traj, RHO0, H, mass)
    assert np.all(err_max < 1e-12) and np.all(err_mean < 1e-12)


def test_compressed_lattice_has_known_density_error():
    c = 0.9
    pts, kinds = walled_block(spacing=c)
    mass = RHO0 / lattice_sum(1.0)  # calibrated for the rest spacing 1
    expected = lattice_sum(c) / lattice_sum(1.0) - 1.0
    assert expected == pytest.approx(1 / c**2 - 1, rel=0.05)  # about the area ratio
    err_mean, err_max = density_error(traj_of(pts[None], kinds=kinds), RHO0, H, mass)
    np.testing.assert_allclose(err_mean, expected, rtol=1e-10)
    np.testing.assert_allclose(err_max, expected, rtol=1e-10)


@pytest.mark.parametrize("offset", [0.0, 0.37, 0.5])
def test_volume_error_sees_volume_not_arrangement(offset):
    # a walled rest lattice at any offset to the grid: no volume error (partition of unity)
    pts, kinds = walled_block(n=10, layers=3)
    pts = pts + offset + 1.0
    fluid = kinds == 0
    grid = (20, 20)
    assert volume_error(traj_of(pts[None], kinds=kinds), 1.0, 1.0, grid)[0] < 1e-12
    # a lattice compressed by c in both directions: 1 / c^2 - 1 in volume, in the interior
    c = 0.95
    centre = pts[fluid].mean(axis=0)
    squeezed = pts.copy()
    squeezed = centre + (squeezed - centre) * c
    inner = fluid & (np.abs(pts - centre).max(axis=1) < 2.5)
    err = volume_error(traj_of(squeezed[None], kinds=np.where(inner, 0, 1).astype(np.int8)), 1.0, 1.0, grid)[0]
    assert err == pytest.approx(1 / c**2 - 1, rel=0.02)
    # pairing: every other interior fluid particle moved 0.4 cells towards its right neighbour.
    # The SPH summation (support 2h) reads 0.090 compression, the volume measure 0.022-0.031
    paired = pts.copy()
    movers = fluid & (np.round(pts[:, 0] - offset - 1.0).astype(int) % 2 == 0) & (np.abs(pts - centre).max(axis=1) < 4)
    paired[movers, 0] += 0.4
    tr = traj_of(paired[None], kinds=kinds)
    sph = density_error(tr, RHO0, H, RHO0 / lattice_sum(1.0))[0][0]
    vol = volume_error(tr, 1.0, 1.0, grid)[0]
    assert sph > 0.08 and vol < 0.4 * sph


def test_under_dense_particles_count_as_zero_error():
    pts = lattice(6, 6)  # no boundary: edge particles are under-dense, interior about rho0
    err_mean, err_max = density_error(traj_of(pts[None]), RHO0, H, RHO0 / lattice_sum(1.0))
    assert err_mean[0] < 1e-12 and err_max[0] < 1e-12


def test_kinetic_energy_and_rest_speed_at_constant_speed():
    pts = lattice(4, 5)
    kinds = np.zeros(20, np.int8)
    kinds[-4:] = 1  # boundary particles: their (nonsense) velocities must be ignored
    n_frames = 6
    v = np.zeros((n_frames, 20, 2))
    v[:, :, 0], v[:, :, 1] = 3.0, 4.0
    v[:, -4:] = 100.0
    traj = traj_of(np.repeat(pts[None], n_frames, 0), velocities=v, kinds=kinds)
    np.testing.assert_allclose(kinetic_energy(traj, 2.0), 0.5 * 2.0 * 25.0 * 16)
    assert rest_speed(traj) == pytest.approx(5.0)

    # Speed k in frame k: the second half is frames 3, 4, 5.
    v = np.zeros((n_frames, 20, 2))
    v[:, :, 1] = np.arange(n_frames)[:, None]
    assert rest_speed(traj_of(traj.positions, velocities=v)) == pytest.approx(4.0)


def test_identical_runs_have_zero_errors():
    pts = lattice(10, 10)
    traj = traj_of(np.repeat(pts[None], 25, 0))
    assert mse20(traj, traj) == 0.0
    np.testing.assert_array_equal(chamfer(traj, traj, 1.0), 0.0)


@pytest.mark.parametrize(("shift", "mse"), [((0.2, 0.0), 0.02), ((0.2, 0.2), 0.04)])
def test_shifted_copy_has_known_mse20_and_chamfer(shift, mse):
    pts = lattice(10, 10)
    ref = traj_of(np.repeat(pts[None], 30, 0))
    moved = ref.positions + np.array(shift)
    moved[0] = ref.positions[0]  # shared initial state
    moved[21:] += 50.0  # beyond the MSE20 horizon: must not count
    model = traj_of(moved)
    assert mse20(ref, model) == pytest.approx(mse)  # LagrangeBench: mean over particles and axes
    np.testing.assert_allclose(chamfer(ref, model, 1.0)[1:21], np.hypot(*shift))


def test_mse20_uses_available_frames_of_a_short_run():
    pts = lattice(3, 3)
    ref = traj_of(np.repeat(pts[None], 30, 0))
    model = traj_of(ref.positions[:5] + np.array([0.0, 0.3]))
    assert mse20(ref, model) == pytest.approx(0.045)
    assert len(chamfer(ref, model, 1.0)) == 5


def test_chamfer_distance_matches_brute_force_on_random_sets():
    rng = np.random.default_rng(2)
    a = rng.random((700, 2)) * [30, 10]
    b = np.concatenate([rng.random((300, 2)) * 40 - 5, rng.normal(size=(20, 2)) * 300])  # sparse far tail
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    expected = 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())
    assert chamfer_distance(a, b, 1.0) == pytest.approx(expected, rel=1e-12)


def test_chamfer_of_unequal_sets_with_outlier():
    a = lattice(5, 5)[None]
    b = a.copy()
    b[0, 0] = [1e9, -1e9]  # a blown-up particle far away
    pa, pb = a[0], b[0]
    d_ab = np.linalg.norm(pa[:, None] - pb[None], axis=-1)
    expected = 0.5 * (d_ab.min(axis=1).mean() + d_ab.min(axis=0).mean())
    np.testing.assert_allclose(chamfer(traj_of(a), traj_of(b), 1.0), expected, rtol=1e-12)


def test_in_solids_and_escaped_counts():
    attrs = {"domain_cells": [10, 8], "wall": 1, "obstacles": np.array([[4.0, 1.0, 6.0, 3.0]])}
    solid = solid_mask_from_attrs(attrs)
    assert solid[0, 4] and solid[4, 1] and solid[5, 2] and not solid[6, 2] and not solid[3, 3]
    fluid_ok = [[2.5, 4.5], [7.5, 5.5], [3.5, 3.5]]
    frame0 = np.array(fluid_ok + [[8.5, 6.5]])
    frame1 = np.array(fluid_ok[:2] + [[4.5, 1.5], [11.0, 4.0]])  # into the obstacle; out of the domain
    frame2 = np.array([[0.5, 4.0], [2.5, 4.5], [-0.1, 3.0], [5.0, np.nan]])  # in the wall; out; non-finite
    traj = traj_of(np.stack([frame0, frame1, frame2]))
    np.testing.assert_array_equal(in_solids(traj, solid, 1.0), [0, 1, 1])
    np.testing.assert_array_equal(escaped(traj, (10, 8), 1.0), [0, 1, 2])


def test_ejected_fraction_after_impact():
    block = lattice(10, 5, origin=(5.5, 10.5))  # y 10.5 .. 14.5, 50 particles
    frames = []
    for k in range(6):
        y_drop = min(3.0 * k, 9.0)  # lands (min y 1.5) at frame 3
        f = block - [0.0, y_drop]
        if k == 1:
            f[:30, 1] = 30.0  # before impact: must not count
        if k == 4:
            f[:10, 1] = 16.0  # above the initial top plus one cell
        if k == 5:
            f[:5, 1] = 16.0
            f[5:10, 1] = 15.2  # above the top, but within the one-cell margin
        frames.append(f)
    traj = traj_of(np.stack(frames))
    assert impact_frame(traj, 1.0) == 3
    assert ejected_fraction(traj, 1.0) == pytest.approx(0.2)


def test_front_position_and_deviation():
    block = lattice(10, 4)  # x 0.5 .. 9.5, width L0 = 10 cells
    n_frames = 11
    ref = traj_of(np.stack([block + [k, 0.0] for k in range(n_frames)]))
    model = traj_of(np.stack([block + [2 * k, 0.0] for k in range(n_frames)]))
    np.testing.assert_allclose(front_position(ref, 1.0), 10.0 + np.arange(n_frames))
    # front_ref = 10 + k, front_model = 10 + 2k: max k / (10 + k) = 0.5 at k = 10
    fd = front_deviation(front_position(ref, 1.0), front_position(model, 1.0))
    assert fd == pytest.approx(0.5)

    # Mirrored flow to the left (the dam-break scene) is detected and measured from the right.
    left = traj_of(np.stack([block - [k, 0.0] for k in range(n_frames)]))
    np.testing.assert_allclose(front_position(left, 1.0), 10.0 + np.arange(n_frames))
    with pytest.raises(ValueError, match="direction"):
        front_position(left, 1.0, direction="up")


def test_evaluate_pair_report(tmp_path):
    attrs = {"domain_cells": [20, 12], "wall": 1, "cell_size": 1.0, "status": "ok"}
    pts, kinds = walled_block(n=6)
    pts = pts + 0.5
    ref = traj_of(np.repeat(pts[None], 24, 0), kinds=kinds, attrs=attrs)
    moved = ref.positions.copy()
    moved[1:, kinds == 0] += [0.1, 0.0]
    model = traj_of(moved[:22], kinds=kinds, attrs=attrs)
    out = tmp_path / "metrics.json"
    report = evaluate_pair(ref, model, RHO0, H, RHO0 / lattice_sum(1.0), out_json=out)
    assert json.loads(out.read_text()) == report
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]
    assert report["n_frames_compared"] == 22
    assert report["mse20"] == pytest.approx(0.005)
    assert report["chamfer_mean"] == pytest.approx(0.1 * 21 / 22)
    assert report["com_distance"] == pytest.approx(0.1 * 21 / 22)
    assert report["reference"]["density_error_max"] < 1e-12
    assert report["model"]["status"] == "ok"
    assert report["reference"]["in_solids"] == 0 and report["reference"]["escaped"] == 0
    assert len(report["series"]["model"]["kinetic_energy"]) == 22
    assert len(report["series"]["reference"]["front_position"]) == 24

    # a stopped run is never rated: no model scalars, no pair metrics, but its frames are plotted
    stopped = traj_of(moved[:22], kinds=kinds, attrs={**attrs, "status": "CFL check failed at step 9"})
    report = evaluate_pair(ref, stopped, RHO0, H, RHO0 / lattice_sum(1.0))
    assert report["model"]["status"] == "CFL check failed at step 9"
    assert all(report["model"][k] is None for k in RUN_METRICS)
    assert all(report[k] is None for k in PAIR_METRICS)
    assert report["reference"]["density_error_max"] < 1e-12
    assert len(report["series"]["model"]["kinetic_energy"]) == 22


def test_runs_with_different_fluid_counts_are_rejected():
    a = traj_of(lattice(3, 3)[None])
    b = traj_of(lattice(3, 4)[None])
    with pytest.raises(ValueError, match="fluid particle counts"):
        mse20(a, b)
