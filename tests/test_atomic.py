"""Atomic writes: readers see the old file or the new one, never a part, and no temp is left."""

import json

import pytest

from nnsph.io.atomic import atomic_path, temp_path, write_json, write_text


def test_write_replaces_and_leaves_no_temp(tmp_path):
    p = tmp_path / "a.json"
    write_json(p, {"x": 1})
    write_json(p, {"x": 2})
    assert json.loads(p.read_text()) == {"x": 2}
    assert sorted(f.name for f in tmp_path.iterdir()) == ["a.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "report.md"
    write_text(p, "old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("interrupted")
    assert p.read_text() == "old" and not temp_path(p).exists()


def test_temp_keeps_the_suffix_and_is_hidden_from_globs(tmp_path):
    t = temp_path(tmp_path / "shard-0003.h5")
    assert t.suffix == ".h5" and t.parent == tmp_path  # same folder: the rename stays on one file system
    t.write_bytes(b"")
    assert list(tmp_path.glob("shard-*.h5")) == []
