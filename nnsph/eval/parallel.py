"""Independent jobs side by side: a local Dask cluster of single-threaded worker processes, or
in this process (workers == 0), with a progress bar (rate, ETA)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any


def default_workers() -> int:
    """One worker per core."""
    return max(1, os.cpu_count() or 1)


class Workers:
    """A pool for several rounds of jobs (`map`), started on first use and kept until closed.

    workers: processes (default: one per core); 0 runs every job here, in order. A worker runs
    one job at a time with one Numba and one torch thread. Use as a context manager.
    """

    def __init__(self, workers: int | None = None):
        self.n = default_workers() if workers is None else int(workers)
        self._cluster = self._client = None

    def __enter__(self) -> "Workers":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._cluster.close()
            self._client = self._cluster = None

    def _start(self):
        if self._client is None:
            from dask.distributed import Client, LocalCluster

            self._cluster = LocalCluster(n_workers=self.n, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=40)
            self._client = Client(self._cluster)
        return self._client

    def map(self, fn: Callable[[Any], Any], jobs: Iterable[Any], label: str = "jobs",
            progress: bool = False) -> Iterator[tuple[Any, Any]]:
        """Yield (job, fn(job)) as jobs finish, in any order; a job's exception is raised here."""
        jobs = list(jobs)
        if not jobs:
            return
        with _Bar(label, len(jobs), progress) as bar:
            if self.n == 0:
                for job in jobs:
                    result = fn(job)
                    bar.advance()
                    yield job, result
                return
            from dask.distributed import as_completed

            client = self._start()
            futures = {client.submit(_single_threaded, fn, job, pure=False): job for job in jobs}
            for fut in as_completed(futures):
                result = fut.result()
                bar.advance()
                yield futures[fut], result


def _single_threaded(fn: Callable[[Any], Any], job: Any) -> Any:
    """fn(job) in a worker, with one Numba thread (thread-local, so set in the task's thread)
    and one torch thread: the pool already runs one job per core."""
    import numba
    import torch

    numba.set_num_threads(1)
    torch.set_num_threads(1)
    return fn(job)


class _Bar:
    """Rich progress over jobs (done / total, jobs per minute, ETA); silent when disabled."""

    def __init__(self, label: str, total: int, enabled: bool):
        self.label, self.total, self.enabled = label, total, enabled
        self.progress = None

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.progress = Progress(TextColumn(self.label), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("{task.fields[rate]:.1f}/min"), TimeRemainingColumn())
            self.progress.__enter__()
            self.task = self.progress.add_task(self.label, total=self.total, rate=0.0)
            self.t0 = time.perf_counter()
            self.done = 0
        return self

    def __exit__(self, *exc):
        if self.progress is not None:
            self.progress.__exit__(*exc)
        return False

    def advance(self) -> None:
        if self.progress is not None:
            self.done += 1
            rate = 60.0 * self.done / max(time.perf_counter() - self.t0, 1e-9)
            self.progress.update(self.task, completed=self.done, rate=rate)
