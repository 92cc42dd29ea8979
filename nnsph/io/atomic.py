"""Atomic file writes: write a hidden temporary sibling, then rename it onto the target.

A reader never sees a half-written file, and an interrupted job leaves the previous version
(or nothing) in place, so long jobs can be resumed. The temporary name keeps the target's
suffix (writers such as `savefig` pick the format from it) and starts with a dot, so globs
like ``shard-*.h5`` never pick it up.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temp_path(path: Path) -> Path:
    """The temporary sibling of `path` that `atomic_path` writes: ``.NAME.tmp.SUFFIX``."""
    return path.with_name(f".{path.name}.tmp{path.suffix}")


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on success rename it onto `path`, on any error
    (or interruption) remove it and re-raise. The parent folder must exist."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` (UTF-8) to `path` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_json(path: str | os.PathLike, data, indent: int = 2, default=None) -> Path:
    """Write `data` as JSON to `path` atomically; returns the path."""
    return write_text(path, json.dumps(data, indent=indent, default=default))


def save_figure(fig, path: str | os.PathLike, **savefig_kw) -> Path:
    """`fig.savefig` to `path` atomically (format from the suffix unless given); returns the path."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **savefig_kw)
    return Path(path)


def torch_save(obj, path: str | os.PathLike) -> Path:
    """`torch.save(obj)` to `path` atomically; returns the path."""
    import torch

    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
    return Path(path)
