"""Events a run publishes while it trains, for listeners in the same process (optuna pruning).

The training loop calls ``publish_test(progress, metrics)`` after each periodic test; a listener
installed with ``listening(callback)`` sees it and may stop the run early by raising ``StopRun``,
which the runner records as status ``stopped`` with the reason.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

from tunekit.errors import TunekitError

Listener = Callable[[int, dict[str, Any]], None]
_listeners: ContextVar[tuple[Listener, ...]] = ContextVar("tunekit_test_listeners", default=())


class StopRun(TunekitError):
    """Raised by a listener to end a run early on purpose (e.g. an optuna trial is pruned)."""

    exit_code = 1


def publish_test(progress: int, metrics: dict[str, Any]) -> None:
    """Tell listeners the result of a periodic test.

    Args:
        progress: training episodes (or env steps, per the budget) completed so far.
        metrics: at least ``success_rate`` (0..1) and ``mean_steps``.
    """
    for listener in _listeners.get():
        listener(progress, metrics)


@contextmanager
def listening(listener: Listener) -> Iterator[None]:
    """Install ``listener`` for periodic test results inside the block."""
    token = _listeners.set((*_listeners.get(), listener))
    try:
        yield
    finally:
        _listeners.reset(token)
