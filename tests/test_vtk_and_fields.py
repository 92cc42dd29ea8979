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
