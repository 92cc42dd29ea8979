"""Per-operation time accumulators for the step and the benchmarks."""

from __future__ import annotations

import time
from contextlib import nullcontext
from typing import Callable


class Timers:
    """Per-operation time accumulators (ms); a no-op unless enabled. `clock`: wall clock by
    default, or e.g. time.process_time (CPU time of this process, as thesis Table 6.1).
    `only`: the section names to time (default all); the others are no-ops, and a pressure
    model whose per-operation sections are all off may run its fused path (one call)."""

    def __init__(self, enabled: bool = False, clock: Callable[[], float] = time.perf_counter,
                 only: frozenset[str] | set[str] | None = None):
        self.enabled = enabled
        self.clock = clock
        self.only = None if only is None else frozenset(only)
        self.total: dict[str, float] = {}
        self.steps = 0

    def wants(self, name: str) -> bool:
        """Whether section `name` is timed."""
        return self.enabled and (self.only is None or name in self.only)

    def section(self, name: str):
        return _Section(self, name) if self.wants(name) else nullcontext()

    def per_step_ms(self) -> dict[str, float]:
        return {k: 1e3 * v / max(self.steps, 1) for k, v in self.total.items()}


class _Section:
    __slots__ = ("t", "name", "t0")

    def __init__(self, t: Timers, name: str):
        self.t, self.name = t, name

    def __enter__(self):
        self.t0 = self.t.clock()

    def __exit__(self, *exc):
        self.t.total[self.name] = self.t.total.get(self.name, 0.0) + self.t.clock() - self.t0


OFF = Timers()  # disabled timers: every section is a no-op
