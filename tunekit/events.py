"""Events a run publishes while it trains or tunes, for listeners in the same process (optuna pruning,
``tunekit view``).

The training loop calls ``publish_test(progress, metrics)`` after each periodic test; a listener
installed with ``listening(callback)`` sees it and may stop the run early by raising ``StopRun``,
which the runner records as status ``stopped`` with the reason.

Progress for watchers (``publish(kind, payload)``, ``watching(watcher)``) goes one way: ``apply``
publishes ``apply.start``, ``apply.sweep`` (each measurement) and ``apply.end``; a production run
``production.start``, ``production.unit``, ``production.end``; training ``train.start``,
``train.row`` (each ``metrics.jsonl`` row) and ``train.sweep`` (env 0's sweep, at most a few per
second). A watcher that raises is told nothing more; the procedure never sees its error.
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


# -- live progress for watchers (tunekit view) ---------------------------------------------------
#
# A second channel, one way: a procedure (apply, training) tells whoever watches what it just did,
# and nothing a watcher does can reach back. A watcher that raises is dropped for the rest of the
# block, with a warning; the procedure goes on as if nobody watched.

Watcher = Callable[[str, dict[str, Any]], None]


class _Guarded:
    """A watcher and whether it failed once (then it is told nothing more)."""

    def __init__(self, watcher: Watcher):
        self.watcher, self.dropped = watcher, False


_watchers: ContextVar[tuple[_Guarded, ...]] = ContextVar("tunekit_watchers", default=())


def watched() -> bool:
    """Whether anyone watches (so a procedure computes what it would publish only then)."""
    return any(not guarded.dropped for guarded in _watchers.get())


def publish(kind: str, payload: dict[str, Any]) -> None:
    """Tell watchers ``kind`` happened (``apply.sweep``, ``train.row``, ...); never raises."""
    for guarded in _watchers.get():
        if guarded.dropped:
            continue
        try:
            guarded.watcher(kind, payload)
        except Exception as exc:  # noqa: BLE001 - a watcher's fault must not stop a tuning
            import warnings

            guarded.dropped = True
            warnings.warn(f"a watcher of tunekit's progress failed and is told nothing more ({type(exc).__name__}: "
                          f"{exc}); the run goes on", RuntimeWarning, stacklevel=2)


@contextmanager
def watching(watcher: Watcher) -> Iterator[None]:
    """Install ``watcher(kind, payload)`` for the progress a procedure publishes inside the block."""
    token = _watchers.set((*_watchers.get(), _Guarded(watcher)))
    try:
        yield
    finally:
        _watchers.reset(token)


def trace_payload(frequencies_mhz, s11, s21=None, passband_mhz=None) -> dict[str, Any]:
    """A sweep as watchers see it: ``f_mhz``, ``s11_db``, ``s21_db`` (or None) as lists, and ``worst``,
    the in-band point of highest |S11| (``{"f_mhz", "db"}``, None without a passband or a point in it).

    Args:
        frequencies_mhz: ``(P,)`` MHz.
        s11: ``(P,)`` complex (numpy or anything ``numpy.asarray`` takes).
        s21: ``(P,)`` complex, or None.
        passband_mhz: ``(low, high)`` MHz.
    """
    import numpy as np

    f = np.asarray(frequencies_mhz, dtype=np.float64).reshape(-1)
    s11_db = 20 * np.log10(np.maximum(np.abs(np.asarray(s11).reshape(-1)), 1e-15))
    s21_db = None if s21 is None else 20 * np.log10(np.maximum(np.abs(np.asarray(s21).reshape(-1)), 1e-15))
    worst = None
    if passband_mhz is not None:
        band = np.nonzero((f >= passband_mhz[0]) & (f <= passband_mhz[1]))[0]
        if band.size:
            i = int(band[np.argmax(s11_db[band])])
            worst = {"f_mhz": float(f[i]), "db": float(s11_db[i])}
    return {"f_mhz": np.round(f, 6).tolist(), "s11_db": np.round(s11_db, 3).tolist(),
            "s21_db": None if s21_db is None else np.round(s21_db, 3).tolist(), "worst": worst}
