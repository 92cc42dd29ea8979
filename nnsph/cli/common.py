"""What every nnsph command shares: the exit codes, error lines, output-path checks and the
entry point's signal handling.

Exit codes, one scheme for every command:

- 0: done;
- 1: the run failed (a simulation stopped by a health check, a training that could not go on);
- 2: bad input (a missing or unreadable file, an invalid scene or config, a bad option, an
  output path that cannot be written), reported before any compute, with nothing written;
- 130 / 143: interrupted by SIGINT (Ctrl-C) / SIGTERM, i.e. 128 + the signal number.
"""

from __future__ import annotations

import functools
import os
import signal
import stat
import threading
from pathlib import Path
from typing import Callable, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
EXIT_SIGINT, EXIT_SIGTERM = 128 + signal.SIGINT, 128 + signal.SIGTERM

err_console = Console(stderr=True, soft_wrap=True, highlight=False)  # long paths stay copy-pasteable


def fail(message: str, code: int = EXIT_BAD_INPUT) -> NoReturn:
    """Print ``error: message`` to stderr and exit with `code` (default 2, bad input)."""
    err_console.print(f"[red]error:[/red] {escape(str(message))}")
    raise typer.Exit(code)


def exit_code(signum: int) -> int:
    """The exit code of a command interrupted by `signum`: 128 + signum (130 SIGINT, 143 SIGTERM)."""
    return 128 + int(signum)


# ---------------------------------------------------------------- output paths


def _nearest_existing(path: Path) -> tuple[Path, os.stat_result | None, str | None]:
    """(the nearest existing path at or above `path`, its stat, a problem reaching it)."""
    a = path
    while True:
        try:
            return a, a.stat(), None
        except (FileNotFoundError, NotADirectoryError):
            if a.parent == a:
                return a, None, None
            a = a.parent
        except OSError as exc:
            return a, None, f"{a} cannot be accessed ({exc.strerror or exc})"


def folder_problem(path: str | os.PathLike) -> str | None:
    """Why `path` cannot be used as an output folder (None if it can): it is a file, it lies
    under a file, or the nearest existing folder is not writable. Writes nothing."""
    p = Path(path)
    a, st, problem = _nearest_existing(p)
    if problem or st is None:
        return problem or f"{a} does not exist"
    if not stat.S_ISDIR(st.st_mode):
        return "is a file, not a folder" if a == p else f"lies under {a}, which is a file"
    if not os.access(a, os.W_OK | os.X_OK):
        return f"{a} is not writable" if a == p else f"cannot be created: {a} is not writable"
    return None


def check_out_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """`path` as an output folder, or exit 2 naming it (see `folder_problem`); creates nothing."""
    problem = folder_problem(path)
    if problem:
        fail(f"{option} {path}: {problem}")
    return Path(path)


def check_out_file(path: str | os.PathLike, option: str) -> Path:
    """`path` as an output file, or exit 2 naming it: a folder, under a file, or not writable."""
    p = Path(path)
    if p.is_dir():
        fail(f"{option} {p}: is a folder, expected a file name")
    problem = folder_problem(p.parent)
    if problem:
        fail(f"{option} {p}: its folder {p.parent} {problem}" if not problem.startswith(str(p.parent))
             else f"{option} {p}: {problem}")
    if p.exists() and not os.access(p, os.W_OK):
        fail(f"{option} {p}: exists and is not writable")
    return p


def run_folder(root: str | os.PathLike, name: str) -> Path:
    """ROOT/NAME for a default output folder; exit 2 if NAME would leave ROOT."""
    root = Path(root)
    out = root / name
    if not out.resolve().is_relative_to(root.resolve()) or out.resolve() == root.resolve():
        fail(f"output folder {out} would lie outside {root}; pass --out")
    return check_out_dir(out)


# ---------------------------------------------------------------- interruption


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt so that every cleanup path runs."""

    signum = signal.SIGTERM


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def _interruption(exc: BaseException) -> tuple[KeyboardInterrupt | None, bool]:
    """(the KeyboardInterrupt behind a SystemExit, whether no command handled it): Typer turns an
    uncaught one into Exit(130) *from* it; a command that caught it has it only as context."""
    seen, e, unhandled = set(), exc, False
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, KeyboardInterrupt):
            return e, unhandled
        unhandled = e.__cause__ is not None
        e = e.__cause__ or e.__context__
    return None, False


def bad_input_exits_2(command: Callable) -> Callable:
    """`command` as a callback that exits 2 with one line for a `TrajectoryError` that reaches it
    (an unusable run: unreadable, malformed, or without the frames asked for) instead of a
    traceback; every other exception passes."""
    @functools.wraps(command)
    def callback(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except ValueError as exc:
            from nnsph.io.trajectory import TrajectoryError  # h5py: not on every command's path

            if isinstance(exc, TrajectoryError):
                fail(str(exc))
            raise

    return callback


class App(typer.Typer):
    """A Typer app whose entry point gives every command the exit-code scheme above: SIGTERM
    raises like Ctrl-C, and an interrupted command exits 128 + the signal number, with one line
    on stderr unless the command said it itself. A `TrajectoryError` out of a command exits 2
    (`bad_input_exits_2`)."""

    def command(self, *args, **kwargs):
        register = super().command(*args, **kwargs)

        def decorator(f: Callable) -> Callable:
            register(bad_input_exits_2(f))
            return f

        return decorator

    def __call__(self, *args, **kwargs):
        main = threading.current_thread() is threading.main_thread()
        old = signal.getsignal(signal.SIGTERM) if main else None
        if main and old is not signal.SIG_IGN:
            signal.signal(signal.SIGTERM, _raise_terminated)
        try:
            return super().__call__(*args, **kwargs)
        except SystemExit as exc:
            interrupt, unhandled = _interruption(exc) if exc.code not in (0, None) else (None, False)
            if interrupt is None:
                raise
            signum = getattr(interrupt, "signum", signal.SIGINT)
            if unhandled:
                err_console.print(f"[yellow]{escape(str(interrupt) or 'interrupted by ' + signal.Signals(signum).name)}"
                                  "[/yellow]")
            raise SystemExit(exit_code(signum)) from None
        finally:
            if main and old is not signal.SIG_IGN:
                signal.signal(signal.SIGTERM, old)
