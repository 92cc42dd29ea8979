"""`nnsph export-vtk` read back with meshio, and `nnsph render --fields` on a bundled scene."""

import tomllib
import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.grid.transfer import grid_to_particles
from nnsph.io.trajectory import read_trajectory
from nnsph.pressure.base import Forces
from nnsph.pressure.factory import pressure_model
from nnsph.render_fields import FieldSource
from nnsph.scene.config import scene_from_dict
from nnsph.sph.params import SPHParams

runner = CliRunner()


@pytest.fixture(scope="module")
def dam_run(tmp_path_factory):
    """7 frames of the bundled dam break (the column has started to fall and compress)."""
    out = tmp_path_factory.mktemp("dam") / "run"
    r = runner.invoke(app, ["simulate", "dam_break", "--frames", "7", "--quiet", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


def test_export_vtk_reads_back_every_field_and_the_series(dam_run, tmp_path):
    r = runner.invoke(app, ["export-vtk", str(dam_run), "--out", str(tmp_path / "vtk"), "--every", "3"])
    assert r.exit_code == 0, r.output
    traj = read_trajectory(dam_run)
    frames = [0, 3, 6]
    series = ET.parse(tmp_path / "vtk" / "trajectory.pvd").getroot()
    assert series.get("type") == "Collection"
    entries = series.find("Collection").findall("DataSet")
    assert [e.get("file") for e in entries] == [f"frame_{k:05d}.vtu" for k in frames]
    np.testing.assert_allclose([float(e.get("timestep")) for e in entries], traj.times[frames], rtol=0, atol=0)
    for k, e in zip(frames, entries):
        mesh = meshio.read(tmp_path / "vtk" / e.get("file"))
        n = traj.n_particles
        np.testing.assert_array_equal(mesh.points[:, :2], traj.positions[k])
        assert (mesh.points[:, 2] == 0).all() and mesh.cells_dict["vertex"].shape == (n, 1)
        pd = mesh.point_data
        np.testing.assert_array_equal(pd["velocity"][:, :2], traj.velocities[k])
        np.testing.assert_array_equal(pd["pressure_force"][:, :2], traj.pressure_forces[k])
        np.testing.assert_array_equal(pd["density"], traj.densities[k])
        np.testing.assert_array_equal(pd["pressure"], traj.pressures[k])
        np.testing.assert_array_equal(pd["kind"], traj.kinds)
    assert np.abs(traj.pressure_forces[6]).max() > 0  # a frame with real forces was compared
    assert runner.invoke(app, ["export-vtk", str(tmp_path / "nope"), "--out", str(tmp_path / "v2")]).exit_code == 2


@pytest.mark.parametrize("field", ["density", "pseudo_pressure", "flags", "force"])
def test_render_fields_writes_a_strip_on_a_bundled_scene(dam_run, field):
    r = runner.invoke(app, ["render", str(dam_run), "--fields", field, "--strip", "every=3"])
    assert r.exit_code == 0, r.output
    png = dam_run / f"fields_{field}_every3.png"
    from matplotlib.image import imread

    img = imread(png)
    assert img.shape[1] > 2.5 * img.shape[0]  # three panels side by side
    assert img[..., :3].std() > 0.05  # not a blank picture


def test_render_fields_video_and_bad_requests(dam_run, tmp_path):
    r = runner.invoke(app, ["render", str(dam_run), "--fields", "force", "--video", str(tmp_path / "f.gif")])
    assert r.exit_code == 0 and (tmp_path / "f.gif").stat().st_size > 0, r.output
    r = runner.invoke(app, ["render", str(dam_run), "--fields", "vorticity"])
    assert r.exit_code == 2 and "density | pseudo_pressure | flags | force" in r.output
    r = runner.invoke(app, ["render", str(dam_run), "--fields", "force", "--model", "grid_eos", "--strip", "every=3"])
    assert r.exit_code == 2 and "needs a grid model" in r.output


def test_field_grids_are_the_model_inputs_and_outputs(dam_run):
    traj = read_trajectory(dam_run)
    scene = scene_from_dict(tomllib.loads(traj.scene))
    P = SPHParams.from_scene(scene)
    x = np.ascontiguousarray(traj.positions[6, traj.fluid])
    # the density grid is a kernel splat of the particle masses; on the rest lattice of frame 0
    # each particle adds rho0 dx^2 (the particle mass is calibrated so the lattice sums to rho0)
    rho = FieldSource(traj, "density").grid(0) * P.rho0
    assert rho.sum() == pytest.approx(traj.fluid.sum() * P.rho0, rel=1e-12)
    assert rho.max() == pytest.approx(P.rho0, rel=1e-12) and P.m != P.rho0 * scene.dx**2
    # the arrows are the cell forces the model interpolates to its particles
    src = FieldSource(traj, "force", pressure_model(scene, "thesis"))
    f_grid = src.forces(6)
    assert np.abs(f_grid).max() > 0
    f = np.empty_like(x)
    grid_to_particles(f_grid, scene.dx, x, f)
    out = Forces.empty(len(x))
    pressure_model(scene, "thesis")(x, np.zeros_like(x), P, out)
    np.testing.assert_allclose(f, out.f, rtol=1e-6, atol=1e-9 * np.abs(out.f).max())
    np.testing.assert_allclose(src.grid(6), src.model.ws.p_grid)


# ---------------------------------------------------------------- runs with nothing true to draw


@pytest.fixture(scope="module")
def broken_runs(dam_run, tmp_path_factory):
    """The dam run rewritten twice: without frames (a run killed before its first frame), and
    with NaN fluid positions from frame 3 on (a run that blew up)."""
    import dataclasses

    from nnsph.io.trajectory import write_trajectory

    traj, root = read_trajectory(dam_run), tmp_path_factory.mktemp("broken")
    empty = dataclasses.replace(traj, **{name: getattr(traj, name)[:0] for name in (
        "positions", "velocities", "pressure_forces", "densities", "pressures", "times")}, attrs={**traj.attrs,
                                "status": "interrupted"})
    write_trajectory(root / "empty", empty)
    pos = traj.positions.copy()
    pos[3:, traj.fluid] = np.nan
    write_trajectory(root / "nan", dataclasses.replace(traj, positions=pos, attrs={**traj.attrs, "status": "nan"}))
    return root / "empty", root / "nan"


def test_render_fields_force_refuses_a_frame_without_finite_forces(dam_run, broken_runs, monkeypatch, tmp_path):
    _, nan_run = broken_runs
    r = runner.invoke(app, ["render", str(nan_run), "--fields", "force", "--strip", "every=3"])
    assert r.exit_code == 2, r.output
    text = " ".join(r.output.split())
    assert "'dam_break' (status 'nan'): frame 3" in text and "not finite" in text and "frames 0-2" in text
    assert not list(nan_run.glob("fields_*"))
    r = runner.invoke(app, ["render", str(nan_run), "--fields", "force", "--video", str(tmp_path / "f.gif")])
    assert r.exit_code == 2 and "frame 3" in r.output and not (tmp_path / "f.gif").exists()
    # finite positions, but a model whose cell forces are NaN (NaN weights): refused as well
    traj = read_trajectory(dam_run)
    src = FieldSource(traj, "force", pressure_model(scene_from_dict(tomllib.loads(traj.scene)), "thesis"))
    run_model = FieldSource._run_model

    def nan_forces(self, k):
        run_model(self, k)
        self.model.ws.f_grid[...] = np.nan

    monkeypatch.setattr(FieldSource, "_run_model", nan_forces)
    from nnsph.render_fields import FieldError, render_field_strip

    with pytest.raises(FieldError, match=r"frame 0 .*cell forces of model .* not finite"):
        render_field_strip(src, tmp_path / "s.png", every=2)
    assert not (tmp_path / "s.png").exists()


def test_a_run_without_frames_is_refused_by_render_and_export_vtk(broken_runs, tmp_path):
    empty, _ = broken_runs
    for args in (["render", str(empty), "--video", str(tmp_path / "v.mp4")],
                 ["render", str(empty), "--strip", "every=2"], ["render", str(empty)],
                 ["export-vtk", str(empty), "--out", str(tmp_path / "vtk")]):
        r = runner.invoke(app, args)
        assert r.exit_code == 2, (args, r.output)
        assert "holds no frames" in r.output and "'dam_break' (status 'interrupted')" in r.output, args
        assert not isinstance(r.exception, ValueError)  # a clean exit, no traceback
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no video, no empty .pvd
