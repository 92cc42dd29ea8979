"""Reading the text inputs a user names (scene and config TOML, metadata.json) with one clear error.

A folder, a binary file, bytes that are not UTF-8 or a file the user may not read each raise
`UnreadableFileError` naming the file and what is wrong with it, instead of the
IsADirectoryError or UnicodeDecodeError a plain ``Path.read_text`` lets escape.
"""

from __future__ import annotations

import os
from pathlib import Path


class UnreadableFileError(ValueError):
    """An input file is missing, a folder, binary, not UTF-8 or not readable; the message names it."""


def read_text(path: str | os.PathLike, what: str = "file") -> str:
    """The UTF-8 text of `path`; `what` names the expected content in the message ("scene file")."""
    path = Path(path)
    if path.is_dir():
        raise UnreadableFileError(f"{path}: is a folder, expected a {what}")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise UnreadableFileError(f"{path}: no such {what}") from None
    except OSError as exc:
        raise UnreadableFileError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if b"\x00" in data:  # UTF-8 text never holds NUL; HDF5, zip and torch files do
        raise UnreadableFileError(f"{path}: is a binary file, expected a {what} (UTF-8 text)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UnreadableFileError(f"{path}: is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                                  f"expected a {what}") from None


def read_toml(path: str | os.PathLike, what: str, error: type[Exception]) -> dict:
    """The TOML table of `path` (`read_text` checks); any failure raises `error` with a message
    naming the file."""
    import tomllib

    try:
        return tomllib.loads(read_text(path, what))
    except UnreadableFileError as err:
        raise error(str(err)) from None
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: not valid TOML: {err}") from None
