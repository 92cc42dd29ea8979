"""`nnsph compare` on hostile input: copied, moved and tampered output folders, clashing scene
names, unsafe model names, failed members and Ctrl-C."""

from __future__ import annotations

import json
import re
import shutil

import pytest
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.eval.compare import failed_runs
from nnsph.io.trajectory import read_trajectory
from nnsph.scene.config import load_scene, scene_to_toml

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("one_thread")


def _compare(scene_file, out, frames, *extra):
    return runner.invoke(app, ["compare", "--model", "oracle", "--scenes", str(scene_file), "--ensemble", "2",
                               "--frames", str(frames), "--workers", "0", "--out", str(out), "--quiet", *extra])


def _numbers(out):
    """comparison.json without what differs between two scorings of the same runs."""
    res = json.loads((out / "comparison.json").read_text())
    return {s: {m: e["ensemble"]["pair"] for m, e in r["models"].items()} | {"floor": r["noise_floor"]}
            for s, r in res["results"].items()}


@pytest.fixture(scope="module")
def first(scene_file, tmp_path_factory):
    """A finished 6-frame comparison, and its numbers."""
    out = tmp_path_factory.mktemp("cmp") / "out"
    r = _compare(scene_file, out, 6)
    assert r.exit_code == 0, r.output
    return out, _numbers(out)


def test_a_copied_folder_resumes_from_its_own_runs(scene_file, tmp_path):
    out, copy = tmp_path / "out", tmp_path / "copy"
    assert _compare(scene_file, out, 6).exit_code == 0
    numbers = _numbers(out)
    shutil.copytree(out, copy)
    r = _compare(scene_file, out, 4)  # the original folder reused for a shorter comparison
    assert r.exit_code == 0, r.output
    assert read_trajectory(out / "runs" / "tiny_dam" / "oracle" / "1").n_frames == 4
    run_json = json.loads((copy / "runs" / "tiny_dam" / "oracle" / "1" / "run.json").read_text())
    assert "dir" not in run_json["info"]  # no path in the record: it would name the original folder
    stamp = (copy / "runs" / "tiny_dam" / "oracle" / "1" / "trajectory.h5").stat().st_mtime_ns
    r = _compare(scene_file, copy, 6, "--resume")
    assert r.exit_code == 0, r.output
    assert (copy / "runs" / "tiny_dam" / "oracle" / "1" / "trajectory.h5").stat().st_mtime_ns == stamp  # reused
    assert _numbers(copy) == numbers != _numbers(out)


def test_a_moved_folder_resumes_without_a_traceback(scene_file, tmp_path):
    out = tmp_path / "a"
    assert _compare(scene_file, out, 5).exit_code == 0
    numbers = _numbers(out)
    moved = tmp_path / "b"
    out.rename(moved)
    r = _compare(scene_file, moved, 5, "--resume")
    assert r.exit_code == 0, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    assert _numbers(moved) == numbers and not out.exists()


def test_a_resume_from_runs_that_do_not_match_is_refused(scene_file, first, tmp_path):
    out, _ = first
    # another frame count than the runs were made with: another configuration
    copy = tmp_path / "c1"
    shutil.copytree(out, copy)
    r = _compare(scene_file, copy, 7, "--resume")
    assert r.exit_code == 2 and "another configuration" in r.output, r.output
    # a trajectory of another length than its run.json records (a folder changed after its run)
    short = tmp_path / "short"
    assert _compare(scene_file, short, 4).exit_code == 0
    member = copy / "runs" / "tiny_dam" / "oracle" / "1"
    shutil.copy(short / "runs" / "tiny_dam" / "oracle" / "1" / "trajectory.h5", member / "trajectory.h5")
    r = _compare(scene_file, copy, 6, "--resume")
    assert r.exit_code == 2, r.output
    assert "holds 4 frames" in r.output and "records 6 frames" in r.output and "Traceback" not in r.output
    # a run.json that is no run record
    shutil.copy(out / "runs" / "tiny_dam" / "oracle" / "1" / "trajectory.h5", member / "trajectory.h5")
    for text in ("{not json", '["a list"]', '{"key": {}, "info": 3}'):
        (member / "run.json").write_text(text)
        r = _compare(scene_file, copy, 6, "--resume")
        assert r.exit_code == 2 and "run.json" in r.output and "run record" in r.output, (text, r.output)


def test_two_scenes_of_one_name_are_refused_naming_both(tmp_path):
    db = tmp_path / "db.toml"
    db.write_text(scene_to_toml(load_scene("dam_break")))  # a scene file named dam_break too
    out = tmp_path / "o"
    r = runner.invoke(app, ["compare", "--model", "oracle", "--scenes", f"dam_break,{db}", "--out", str(out)])
    assert r.exit_code == 2, r.output
    text = " ".join(r.output.split())
    assert "dam_break and" in text and str(db) in text and "'dam_break'" in text
    assert not out.exists()


@pytest.mark.parametrize("name", ["../../evil", "a/b", ".hidden", "x" * 129, "sp ace"])
def test_unsafe_model_names_are_refused(scene_file, tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["compare", "--model", f"{name}=oracle", "--scenes", str(scene_file), "--out", "o"])
    assert r.exit_code == 2 and "--model" in r.output and "may hold only" in r.output, r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written, inside or outside
    r = runner.invoke(app, ["compare", "--model", name, "--scenes", str(scene_file), "--out", "o"])
    assert r.exit_code == 2 and "may hold only" in r.output, r.output


def test_failed_runs_lists_every_member_that_is_not_ok():
    def entry(ref, models):
        return {"reference_status": ref,
                "models": {m: {"ensemble": {"status": {"model": st}}} for m, st in models.items()}}

    result = {"scenes": ["a", "b"],
              "results": {"a": entry(["ok", "ok"], {"m": ["ok", "nan at step 3"], "n": ["ok", "ok"]}),
                          "b": entry(["blow-up", "ok"], {"m": ["ok", "ok"], "n": ["ok", "ok"]})}}
    assert failed_runs(result) == ["a m member 1: nan at step 3", "b WCSPH member 0: blow-up"]
    result["results"]["a"]["models"]["m"]["ensemble"]["status"]["model"][1] = "ok"
    result["results"]["b"]["reference_status"][0] = "ok"
    assert failed_runs(result) == []


def test_compare_exits_1_after_the_report_when_a_member_failed(scene_file, tmp_path):
    blow = tmp_path / "blow.toml"  # far too fast for its time step: the CFL check stops every run at once
    blow.write_text(re.sub(r"velocity = \[0\.0, 0\.0\]", "velocity = [2000.0, 0.0]", scene_file.read_text(), count=1))
    out = tmp_path / "o"
    r = _compare(blow, out, 4)
    assert r.exit_code == 1, r.output
    assert (out / "comparison.json").is_file() and (out / "comparison.md").is_file()
    assert "failed run, not rated: tiny_dam oracle member 1: CFL check failed" in " ".join(r.output.split())
    res = json.loads((out / "comparison.json").read_text())
    assert len(failed_runs(res)) == 4  # WCSPH's two members and the oracle's


def test_ctrl_c_exits_130_with_what_was_kept_and_how_to_resume(scene_file, tmp_path, monkeypatch):
    import nnsph.eval.compare as cmp

    run_member, calls = cmp.run_member, []

    def interrupted_third(job, *args, **kwargs):  # Ctrl-C while the third member runs
        calls.append(job)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return run_member(job, *args, **kwargs)

    monkeypatch.setattr(cmp, "run_member", interrupted_third)
    out = tmp_path / "o"
    r = _compare(scene_file, out, 4)
    assert r.exit_code == 130, r.output
    text = " ".join(r.output.split())
    assert "interrupted by SIGINT: 2 of 4 member runs finished and kept" in text and "no report written" in text
    assert "Continue with: nnsph compare --model oracle=oracle" in text and text.endswith("--resume")
    assert f"--scenes {scene_file} " in text  # the scene as given (a file), not its name
    assert "Traceback" not in r.output and not (out / "comparison.json").exists()
    assert len(list((out / "runs").glob("*/*/*/run.json"))) == 2
    monkeypatch.setattr(cmp, "run_member", run_member)
    calls.clear()
    monkeypatch.setattr(cmp, "score_pair", lambda job: (_ for _ in ()).throw(KeyboardInterrupt()))
    r = _compare(scene_file, out, 4, "--resume")  # interrupted while scoring: every run is kept
    assert r.exit_code == 130 and "4 of 4 member runs finished" in " ".join(r.output.split()), r.output
