"""What a new user hits: output paths checked before any compute, unreadable inputs, strict scene
types and names, one exit-code scheme, and `generate --resume` refusing another config's folder."""

import os
import signal
from pathlib import Path

import h5py
import pytest
import typer
from typer.testing import CliRunner

from nnsph.cli import common
from nnsph.cli.main import app
from nnsph.scene.config import SceneError, load_scene, scene_from_dict, scene_to_toml

runner = CliRunner()
TINY = {"name": "tiny_box", "domain": {"cells": [24, 24], "wall": 1}, "fluid": [{"min": [14, 1], "max": [23, 12]}],
        "physics": {"sound_speed": 120.0}, "time": {"frames": 3}}


def snapshot(root: Path) -> dict:
    """Every file under root with its bytes (folders too), to show nothing was written."""
    return {p.relative_to(root).as_posix(): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A finished 3-frame run of the tiny scene (input for render, export-*)."""
    root = tmp_path_factory.mktemp("run")
    (root / "tiny.toml").write_text(scene_to_toml(scene_from_dict(TINY)))
    r = runner.invoke(app, ["simulate", str(root / "tiny.toml"), "--out", str(root / "run"), "--quiet"])
    assert r.exit_code == 0, r.output
    return root / "run"


# every command that writes, with {out} for its output path and {run} for a finished run
WRITERS = {
    "simulate": ["simulate", "dam_break", "--out", "{out}", "--frames", "2", "--quiet"],
    "evaluate": ["evaluate", "dam_break", "--model", "oracle", "--out", "{out}", "--frames", "2", "--quiet"],
    "bench --json": ["bench", "dam_break", "--steps", "2", "--warmup", "0", "--json", "{out}"],
    "generate": ["generate", "thesis_model1", "--out", "{out}", "--workers", "0", "--frames", "2"],
    "train": ["train", "{run}", "--out", "{out}", "--epochs", "1"],
    "reproduce": ["reproduce", "--out", "{out}"],
    "export-lagrangebench": ["export-lagrangebench", "{run}", "--out", "{out}"],
    "export-vtk": ["export-vtk", "{run}", "--out", "{out}"],
    "dataset plot": ["dataset", "plot", "{run}", "--out", "{out}"],
    "demo": ["demo", "--out", "{out}", "--frames", "2"],
    "render --video": ["render", "{run}", "--video", "{out}"],
}


@pytest.mark.parametrize("command", WRITERS)
@pytest.mark.parametrize("case", ["under a file", "a file", "unwritable"])
def test_output_path_checked_before_any_compute(tmp_path, run_dir, monkeypatch, command, case):
    afile = tmp_path / "afile.txt"
    afile.write_text("keep me")
    locked = tmp_path / "locked"
    locked.mkdir()
    adir = tmp_path / "adir"
    adir.mkdir()
    out = {"under a file": afile / "sub", "a file": afile, "unwritable": locked / "out"}[case]
    named = {"under a file": afile, "a file": afile, "unwritable": locked}[case]
    if command in ("bench --json", "render --video"):  # file outputs: "a file" is a folder given as the file
        suffix = ".json" if command == "bench --json" else ".gif"
        out, named = (adir, adir) if case == "a file" else (out.with_suffix(suffix), named)
    if case == "unwritable":
        locked.chmod(0o555)
        if os.access(locked, os.W_OK):  # root writes anywhere: make the check see a read-only folder
            real = os.access
            monkeypatch.setattr(common.os, "access", lambda p, mode, **kw: Path(p) != locked and real(p, mode, **kw))
    before = snapshot(tmp_path)
    args = [a.format(out=out, run=run_dir) for a in WRITERS[command]]
    try:
        r = runner.invoke(app, args)
    finally:
        locked.chmod(0o755)
    assert r.exit_code == 2, r.output
    assert str(named) in r.output and "Traceback" not in r.output
    assert snapshot(tmp_path) == before


def test_unreadable_inputs_are_exit_2_naming_the_file(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\x89HDF\r\n\x1a\n\x00\x00\x00")
    latin = tmp_path / "latin.toml"
    latin.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    plain = tmp_path / "plain"
    plain.mkdir()
    for path in (binary, latin, folder, plain):
        for cmd in (["simulate", str(path), "--quiet", "--out", str(tmp_path / "o")],
                    ["generate", str(path), "--out", str(tmp_path / "g")],
                    ["evaluate", str(path), "--out", str(tmp_path / "e")]):
            r = runner.invoke(app, cmd)
            assert r.exit_code == 2 and str(path) in r.output and "Traceback" not in r.output, (cmd, r.output)
    assert "not UTF-8" in runner.invoke(app, ["simulate", str(latin)]).output
    assert "binary" in runner.invoke(app, ["simulate", str(binary)]).output
    assert "is a folder" in runner.invoke(app, ["simulate", str(plain)]).output
    for meta in (binary, latin):  # metadata.json that is binary or not UTF-8; or a folder
        ds = tmp_path / f"ds_{meta.stem}"
        ds.mkdir()
        (ds / "metadata.json").write_bytes(meta.read_bytes())
        r = runner.invoke(app, ["dataset", "info", str(ds)])
        assert r.exit_code == 2 and str(ds / "metadata.json") in r.output
    (tmp_path / "ds_dir" / "metadata.json").mkdir(parents=True)
    r = runner.invoke(app, ["dataset", "info", str(tmp_path / "ds_dir")])
    assert r.exit_code == 2 and "metadata.json" in r.output
    for model in (plain, binary):  # a folder without model.pt, a binary non-model
        r = runner.invoke(app, ["simulate", "dam_break", "--solver", "neural", "--model", str(model), "--frames", "2"])
        assert r.exit_code == 2 and str(model) in r.output, r.output


@pytest.mark.parametrize("override, key", [
    ("physics.gravity=[true, -9.81]", "physics.gravity[0]"), ("physics.gravity=[nan, 0]", "physics.gravity[0]"),
    ("physics.rest_density=inf", "physics.rest_density"), ("physics.rest_density='1000'", "physics.rest_density"),
    ("domain.wall=true", "domain.wall"), ("time.dt=nan", "time.dt"), ("physics.sound_speed=-inf", "physics.sound_speed"),
    ("fluid=1", "fluid"), ('name="a\\"b"', "name"), ('name="../../x"', "name"), ("name='.hidden'", "name"),
])
def test_strict_scene_values_are_scene_errors(override, key):
    with pytest.raises(SceneError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_scene("dam_break", [override])
    r = runner.invoke(app, ["simulate", "dam_break", "--set", override, "--frames", "2"])
    assert r.exit_code == 2 and key in r.output


def test_gravity_true_is_not_one():
    scene = scene_from_dict(TINY)
    assert scene_from_dict({**TINY, "physics": {"gravity": [1, -9.81]}}).physics.gravity == (1.0, -9.81)
    with pytest.raises(SceneError, match="not a bool"):
        scene_from_dict({**TINY, "physics": {"gravity": [True, -9.81]}})
    assert scene.physics.gravity == (0.0, -9.81)


def test_every_written_scene_toml_loads_again_and_default_names_are_safe(tmp_path):
    odd = tmp_path / "my scene (v2).toml"
    odd.write_text(scene_to_toml(scene_from_dict(TINY)).replace('name = "tiny_box"\n', ""))
    scene = load_scene(odd)
    assert scene.name == "my_scene__v2_"
    assert load_scene(_write(tmp_path / "rt.toml", scene_to_toml(scene))) == scene


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_default_run_folder_stays_under_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(scene_to_toml(scene_from_dict({**TINY, "name": "a..b"})))
    r = runner.invoke(app, ["simulate", "s.toml", "--quiet", "--frames", "2"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "runs" / "a..b-wcsph" / "trajectory.h5").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs", "s.toml"]
    r = runner.invoke(app, ["simulate", "s.toml", "--solver", "../../x", "--frames", "2"])
    assert r.exit_code == 2 and "--solver" in r.output
    with pytest.raises(typer.Exit):
        common.run_folder(tmp_path / "runs", "../escape")


def test_simulate_exit_codes(tmp_path):
    assert runner.invoke(app, ["simulate", "dam_break", "--set", "time.dt=0.02", "--frames", "30", "--quiet",
                               "--out", str(tmp_path / "blow")]).exit_code == common.EXIT_FAILED
    assert runner.invoke(app, ["simulate", "dam_break", "--bogus"]).exit_code == common.EXIT_BAD_INPUT
    assert runner.invoke(app, ["simulate", "no_such_scene"]).exit_code == common.EXIT_BAD_INPUT


def test_entry_point_exits_128_plus_the_signal(capsys):
    """`App` (the `nnsph` entry point): Ctrl-C -> 130, SIGTERM -> 143 with one line, also when the
    command caught the interrupt itself (train does, to print how to resume)."""
    demo = common.App()

    @demo.command()
    def work(how: str) -> None:
        if how == "sigterm":
            os.kill(os.getpid(), signal.SIGTERM)  # the entry point's handler raises Terminated
            raise AssertionError("SIGTERM did not interrupt")
        if how == "caught":
            try:
                raise common.Terminated()
            except KeyboardInterrupt:
                print("stopped; resume with --resume")
                raise typer.Exit(130) from None
        raise KeyboardInterrupt

    for how, code in (("ctrl-c", 130), ("sigterm", 143), ("caught", 143)):
        with pytest.raises(SystemExit) as exit_:
            demo([how])
        assert exit_.value.code == code, how
    err = capsys.readouterr()
    assert err.err.count("interrupted by") == 2 and "resume with --resume" in err.out
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


# ---------------------------------------------------------------- generate --resume


@pytest.fixture(scope="module")
def model1_dir(tmp_path_factory):
    """thesis_model1 (six random falling scenes) at 2 frames per simulation."""
    out = tmp_path_factory.mktemp("gen") / "d"
    r = runner.invoke(app, ["generate", "thesis_model1", "--out", str(out), "--workers", "0", "--frames", "2"])
    assert r.exit_code == 0, r.output
    return out


def test_resume_into_another_configs_folder_is_refused_and_changes_nothing(model1_dir):
    before = snapshot(model1_dir)
    r = runner.invoke(app, ["generate", "thesis_model2", "--out", str(model1_dir), "--resume", "--workers", "0",
                            "--frames", "2"])
    assert r.exit_code == 2, r.output
    assert "--resume refused" in r.output and "differing keys: augment, name, source" in r.output
    r = runner.invoke(app, ["generate", "thesis_model1", "--out", str(model1_dir), "--resume", "--workers", "0",
                            "--frames", "3"])
    assert r.exit_code == 2 and "differing keys: frames" in r.output and "2 in the folder, 3 now" in r.output
    assert snapshot(model1_dir) == before
    r = runner.invoke(app, ["generate", "thesis_model1", "--out", str(model1_dir), "--resume", "--workers", "0",
                            "--frames", "2"])
    assert r.exit_code == 0, r.output  # the same config resumes (nothing to do)
    assert snapshot(model1_dir) == before


def test_resume_refuses_shards_of_another_scene_or_without_a_record(model1_dir, tmp_path):
    import json
    import shutil

    d = tmp_path / "d"
    shutil.copytree(model1_dir, d)
    (d / "shard-0003.h5").unlink()  # an interrupted generation: one shard to redo
    with h5py.File(d / "shard-0001.h5", "r+") as f:
        info = json.loads(f.attrs["info"])
        f.attrs["info"] = json.dumps({**info, "scene_hash": "0" * 64})
    r = runner.invoke(app, ["generate", "thesis_model1", "--out", str(d), "--resume", "--workers", "0", "--frames", "2"])
    assert r.exit_code == 2 and "shard-0001.h5" in r.output and "differing key: scene" in r.output
    assert not (d / "shard-0003.h5").exists()
    with h5py.File(d / "shard-0001.h5", "r+") as f:
        f.attrs["info"] = json.dumps({k: v for k, v in info.items() if k != "generation"})
    r = runner.invoke(app, ["generate", "thesis_model1", "--out", str(d), "--resume", "--workers", "0", "--frames", "2"])
    assert r.exit_code == 2 and "does not record the generation config" in r.output
    with h5py.File(d / "shard-0001.h5", "r+") as f:
        f.attrs["info"] = json.dumps(info)
    r = runner.invoke(app, ["generate", "thesis_model1", "--out", str(d), "--resume", "--workers", "0", "--frames", "2"])
    assert r.exit_code == 0 and (d / "shard-0003.h5").exists()
    assert json.loads((d / "metadata.json").read_text())["shards_info"][3]["generation"]["frames"] == 2
