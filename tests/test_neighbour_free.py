"""A model step (per-cell MLP, U-Net, grid EOS) with the grid viscosity runs no neighbour search;
WCSPH, and a model step with WCSPH's viscosity, do."""

import numpy as np
import pytest

import nnsph.simulation as simulation
from nnsph.pressure.factory import pressure_model
from nnsph.pressure.unet import untrained_unet
from nnsph.scene.config import load_scene
from nnsph.sph.neighbours import Neighbours
from nnsph.sph.params import SPHParams


@pytest.fixture
def calls(monkeypatch):
    """Counts of the neighbour search (the cell-list sort every neighbour pass reads) and of the
    neighbour-pass viscosity, during the test."""
    counts = {"search": 0, "sph_viscosity": 0}
    sort, visc = Neighbours.sort, simulation.viscosity

    def counted_sort(self, x):
        counts["search"] += 1
        return sort(self, x)

    def counted_viscosity(*args):
        counts["sph_viscosity"] += 1
        return visc(*args)

    monkeypatch.setattr(Neighbours, "sort", counted_sort)
    monkeypatch.setattr(simulation, "viscosity", counted_viscosity)
    return counts


def _model(kind, scene):
    if kind == "unet":
        return untrained_unet(scene, SPHParams.from_scene(scene))
    return pressure_model(scene, kind)


@pytest.mark.parametrize("kind", ["thesis", "unet", "grid_eos"])
def test_model_step_runs_no_neighbour_search(kind, calls):
    scene = load_scene("dam_break", ["physics.model_viscosity=grid"])
    sim = simulation.make_simulation(scene, _model(kind, scene))
    x0 = sim.x.copy()
    for _ in range(100):
        sim.step()
    assert calls == {"search": 0, "sph_viscosity": 0}
    assert not sim.searches_neighbours
    assert np.abs(sim.x - x0).max() > 0.01  # the fluid moved (gravity and the model's forces)
    assert np.abs(sim.a_visc).max() > 0.0  # and felt the grid viscosity


def test_wcsph_and_a_model_with_sph_viscosity_search_neighbours(calls):
    scene = load_scene("dam_break")
    sim = simulation.make_simulation(scene)
    for _ in range(100):
        sim.step()
    assert calls["search"] == 100
    calls.update(search=0, sph_viscosity=0)
    scene = load_scene("dam_break", ["physics.model_viscosity=sph"])
    sim = simulation.make_simulation(scene, pressure_model(scene, "grid_eos"))
    for _ in range(100):
        sim.step()
    assert calls == {"search": 100, "sph_viscosity": 100}


def test_compare_viscosity_option_is_checked(tmp_path):
    from typer.testing import CliRunner

    from nnsph.cli.main import app

    r = CliRunner().invoke(app, ["compare", "--model", "grid_eos", "--viscosity", "pair", "--out", str(tmp_path / "c")])
    assert r.exit_code == 2 and "--viscosity must be grid or sph" in r.output


def test_the_default_model_viscosity_is_wcsphs():
    # the grid viscosity passes fewer quality bars (docs/grid_viscosity.md), so it is opt-in
    assert load_scene("dam_break").physics.model_viscosity == "sph"
