"""Progress bar with ETA and particle-steps/s (rich, which taichi already depends on).

Contract: `RunProgress(total_steps, n_particles, enabled)`; `update(done)`; `close()`. Disabled
(or on a non-terminal without FORCE_PROGRESS) it prints a plain line every ~10% instead, so logs
of headless runs still show progress.
"""
from __future__ import annotations

import os
import sys
import time


class RunProgress:
    def __init__(self, total: int, n_particles: int, enabled: bool = True):
        self.total = max(int(total), 1)
        self.n = n_particles
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self._last_pct = -10
        self._rich = None
        if enabled and (sys.stderr.isatty() or os.environ.get("FORCE_PROGRESS")):
            from rich.progress import (BarColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)
            self._rich = Progress(TextColumn("[bold]DEM"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                                  TextColumn("{task.fields[rate]}"), TimeElapsedColumn(),
                                  TextColumn("ETA"), TimeRemainingColumn(), transient=False)
            self._rich.start()
            self._task = self._rich.add_task("run", total=self.total, rate="")

    def _rate(self, done: int) -> float:
        el = time.perf_counter() - self.t0
        return done * self.n / el if el > 0 else 0.0

    def update(self, done: int):
        if not self.enabled:
            return
        rate = self._rate(done)
        if self._rich is not None:
            self._rich.update(self._task, completed=done, rate=f"{rate:.3g} particle-steps/s")
            return
        pct = 100.0 * done / self.total
        if pct - self._last_pct >= 10 or done == self.total:
            self._last_pct = pct
            el = time.perf_counter() - self.t0
            eta = el * (self.total - done) / done if done else float("nan")
            print(f"  {pct:5.1f}%  step {done}/{self.total}  {rate:.3g} particle-steps/s  "
                  f"elapsed {el:.0f} s  ETA {eta:.0f} s", file=sys.stderr, flush=True)

    def close(self):
        if self._rich is not None:
            self._rich.stop()
            self._rich = None
