"""How a dataset shard records the generation that made it, and the check `generate --resume` runs.

Each shard's ``info`` attribute holds `generation_key` (the config fields that decide its
data), that key's SHA-256 and the SHA-256 of the shard's scene TOML. Resuming into a folder
whose shards were made by another config, or from other scenes, mixes data silently; the
check refuses it before anything is written and names the differing keys.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py


class ResumeError(ValueError):
    """`--resume` into a folder made by another generation config; the message names the keys."""


def generation_key(config: dict, frames: int | None = None) -> dict:
    """The fields of a generation config (`GenerateConfig.model_dump(mode="json")`) that decide
    what its shards hold, with the `frames` override applied. The split is left out: it is
    applied when the metadata is written, not in the shards."""
    return {"name": config["name"], "frames": frames or config["frames"], "source": config["source"],
            "augment": config["augment"], "pressure_source": config["pressure_source"],
            "samples": config["samples"], "p0": config["p0"], "position_noise": config["position_noise"],
            **{k: config[k] for k in ("fps", "particles") if config.get(k) not in (None, False)}}


def sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def key_hash(key: dict) -> str:
    """SHA-256 of a generation key as canonical JSON."""
    return sha256(json.dumps(key, sort_keys=True))


def provenance(generation: str, scene_toml: str) -> dict:
    """The shard info entries for a generation key (JSON text) and the shard's scene TOML."""
    key = json.loads(generation)
    return {"generation": key, "generation_hash": key_hash(key), "scene_hash": sha256(scene_toml)}


def read_shard_info(path: Path) -> dict | None:
    """Info of a finished shard, or None when it is missing or unreadable (to be redone)."""
    try:
        with h5py.File(path, "r") as f:
            info = json.loads(f.attrs["info"])
            rows = f["inputs"].shape[0] if "inputs" in f else f["features"].shape[0]
            if rows != info["samples"]:
                return None
            return info
    except (OSError, KeyError, ValueError, TypeError):
        return None


def _short(value, limit: int = 60) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_resume(out: Path, key: dict, scenes: dict[str, tuple[str, str]]) -> None:
    """Raise `ResumeError` unless every readable shard in `out` was made with generation `key`
    and, for the shards of this plan (`scenes`: file name -> (label, scene TOML)), from the same
    scene. Unreadable shards pass: they are simulated again."""
    for path in sorted(out.glob("shard-*.h5")):
        info = read_shard_info(path)
        if info is None:
            continue
        old = info.get("generation")
        if not isinstance(old, dict):
            raise ResumeError(
                f"{path}: --resume refused: the shard does not record the generation config that made it "
                "(written by an older nnsph), so it cannot be checked against this one; nothing was written. "
                "Generate into an empty folder")
        if key_hash(old) != key_hash(key):
            diff = [k for k in sorted(set(old) | set(key)) if old.get(k) != key.get(k)]
            detail = "; ".join(f"{k}: {_short(old.get(k))} in the folder, {_short(key.get(k))} now" for k in diff)
            raise ResumeError(
                f"{out}: --resume refused: {path.name} was made by a different generation config "
                f"(differing keys: {', '.join(diff)}): {detail}. Nothing was written; use another folder "
                "or the config that made it")
        if path.name in scenes and info.get("scene_hash") != sha256(scenes[path.name][1]):
            raise ResumeError(
                f"{out}: --resume refused: {path.name} was simulated from another scene than "
                f"{scenes[path.name][0]!r} of this config (differing key: scene). Nothing was written")
