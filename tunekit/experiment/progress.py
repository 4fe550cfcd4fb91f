"""Progress over a training budget: a rich bar on a terminal, plain log lines otherwise."""

from __future__ import annotations

import os
import sys
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


def format_stats(stats: dict) -> str:
    parts = []
    if stats.get("success_rate") is not None:
        parts.append(f"test success {100 * stats['success_rate']:.0f}%")
    if stats.get("mean_steps") is not None:
        parts.append(f"mean steps {stats['mean_steps']:.1f}")
    if stats.get("steps_per_s") is not None:
        parts.append(f"{stats['steps_per_s']:,.0f} env-steps/s")
    return "  ".join(parts)


class TrainingProgress:
    """Shows ``completed / total`` of a budget with live test success, mean steps and env-steps/s.

    Args:
        total: the budget (episodes or env steps).
        unit: what the budget counts.
        console: where to draw; stderr by default.
        live: draw a live bar; default when the console is a terminal. Otherwise a plain line is
            printed at most every ``log_every_s`` seconds.
        quiet: show nothing (tune workers, benchmarks); default: the environment variable
            ``TUNEKIT_QUIET=1``.
    """

    def __init__(self, total: int, unit: str = "episodes", console: Console | None = None,
                 live: bool | None = None, log_every_s: float = 10.0, quiet: bool | None = None):
        self.total, self.unit = total, unit
        self.console = console or Console(stderr=True)
        self.quiet = os.environ.get("TUNEKIT_QUIET", "") not in ("", "0") if quiet is None else quiet
        self.live = (self.console.is_terminal if live is None else live) and not self.quiet
        self.log_every_s = log_every_s
        self._last_log = 0.0
        self._progress = None
        self.stats: dict = {}
        self.completed = 0

    def __enter__(self) -> "TrainingProgress":
        if self.live:
            self._progress = Progress(
                TextColumn("[bold]training"), BarColumn(), MofNCompleteColumn(), TextColumn(self.unit),
                TimeElapsedColumn(), TextColumn("{task.fields[stats]}"), console=self.console, transient=False,
            )
            self._progress.__enter__()
            self._task = self._progress.add_task("train", total=self.total, stats="")
        self._last_log = time.monotonic()
        return self

    def update(self, completed: int, **stats) -> None:
        """Set the completed amount; keyword stats: success_rate, mean_steps, steps_per_s."""
        self.completed = min(completed, self.total)
        self.stats.update({k: v for k, v in stats.items() if v is not None})
        if self._progress is not None:
            self._progress.update(self._task, completed=self.completed, stats=format_stats(self.stats))
        elif time.monotonic() - self._last_log >= self.log_every_s:
            self._line()

    def _line(self) -> None:
        if self.quiet:
            return
        self._last_log = time.monotonic()
        print(f"[tunekit] {self.completed}/{self.total} {self.unit}  {format_stats(self.stats)}",
              file=sys.stderr, flush=True)

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)
        else:
            self._line()
