"""The view's store: what the page shows, fed by a procedure's events or by files, read by the server.

A procedure publishes (``tunekit.events.publish``) into ``Feed.watch``, which only appends to a
bounded deque and returns: it never blocks, never raises, never waits for a browser. A drain
thread turns what arrives into the page's state and into numbered page events (``type`` =
``meta``, ``sweep``, ``step``, ``row``, ``unit``, ``status``) that the server streams; when the
deque is full (the drain thread starved), the oldest arrivals are dropped and counted, the page
says so, and the run's own files keep every one of them.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

#: arrivals waiting for the drain thread before the oldest are dropped
INTAKE = 4096
#: page events kept for clients that reconnect (older ones get the state anew)
BACKLOG = 4096
#: sweeps (traces) kept in memory; older ones come from their files (``loader``) or are gone
SWEEPS_KEPT = 256
#: training rows sent with the state at most (strided beyond); all stay in memory
ROWS_SHOWN = 5000

_EPISODE_KEYS = ("episode", "env_steps", "steps", "return", "success", "final_return_loss_db")
_TEST_KEYS = ("test", "episode", "env_steps", "success_rate", "mean_steps", "mean_steps_all")


def clean(value: Any) -> Any:
    """``value`` as JSON the browser reads: non-finite floats as None, tuples as lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    if hasattr(value, "tolist"):
        return clean(value.tolist())
    return value


class Feed:
    """What the page shows; thread-safe. ``watch(kind, payload)`` is the watcher to install.

    Args:
        loader: ``loader(index)`` -> the sweep of that index when it is no longer in memory (a
            file-backed source reads its Touchstone file), or None.
    """

    def __init__(self, loader: Callable[[int], dict[str, Any] | None] | None = None):
        self.loader = loader
        self._intake: deque[tuple[str, dict[str, Any]]] = deque(maxlen=INTAKE)
        self._arrived = 0  # appended to the intake (only the watcher thread writes it)
        self._taken = 0  # taken from it (only the drain thread writes it)
        self._wake = threading.Event()
        self._lock = threading.Condition()
        self._events: deque[dict[str, Any]] = deque(maxlen=BACKLOG)
        self.seq = 0
        self.dropped = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.reset_state()

    def reset_state(self) -> None:
        self.meta: dict[str, Any] = {}
        self.status: dict[str, Any] = {"state": "waiting"}
        self.steps: dict[str, list] = {"step": [], "margin_db": [], "worst_return_loss_db": []}
        self.positions: list[float] | None = None
        self.sweeps: deque[dict[str, Any]] = deque(maxlen=SWEEPS_KEPT)
        self.sweep_count = 0
        self.sweep_steps: list[int | None] = []  # the step of every sweep (the replay's labels)
        self.episodes: dict[str, list] = {key: [] for key in _EPISODE_KEYS}
        self.tests: dict[str, list] = {key: [] for key in _TEST_KEYS}
        self.units: list[dict[str, Any]] = []

    # -- the producer's side ------------------------------------------------------------------
    def watch(self, kind: str, payload: dict[str, Any]) -> None:
        """Take one event of a procedure; O(1), never blocks."""
        self._intake.append((kind, payload))
        self._arrived += 1
        self._wake.set()

    # -- the drain thread -----------------------------------------------------------------------
    def start(self) -> "Feed":
        self._thread = threading.Thread(target=self._drain, name="tunekit-view-feed", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.drain_now()

    def _drain(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            self.drain_now()

    def drain_now(self) -> None:
        """Apply every arrival waiting (the drain thread does this; a test or a file source may too)."""
        while True:
            try:
                kind, payload = self._intake.popleft()
            except IndexError:
                break
            self._taken += 1
            self.apply(kind, payload)
        lost = self._arrived - self._taken - len(self._intake)
        if lost > self.dropped:  # the deque forgot its oldest arrivals
            with self._lock:
                self.dropped = lost
                self._emit({"type": "dropped", "dropped": lost})

    # -- state --------------------------------------------------------------------------------
    def apply(self, kind: str, payload: dict[str, Any]) -> None:
        """Turn one event into state and page events (the drain thread, or a file source)."""
        payload = clean(payload)
        with self._lock:
            if kind.endswith(".start"):
                self._start(kind, payload)
            elif kind.endswith(".sweep"):
                self._sweep(kind, payload)
            elif kind in ("apply.step", "journal.step"):
                self._step(payload)
            elif kind == "train.row":
                self._row(payload)
            elif kind == "production.unit":
                self._unit(payload)
            elif kind.endswith(".end") or kind.endswith(".status"):
                self.status = {"state": payload.get("status") or "ended", **payload}
                self._emit({"type": "status", "status": self.status})

    def _start(self, kind: str, payload: dict[str, Any]) -> None:
        procedure = kind.split(".")[0]
        if procedure in ("apply", "journal"):  # a unit begins: its own trace, steps and screws
            units = self.units
            production = self.meta.get("production")
            episodes, tests = self.episodes, self.tests
            self.reset_state()
            self.units, self.episodes, self.tests = units, episodes, tests
            if production is not None:
                payload = {**payload, "production": production}
        if procedure == "production":
            self.meta = {"production": payload, **{k: v for k, v in self.meta.items() if k != "production"}}
        else:
            self.meta = {**self.meta, "kind": procedure, **payload}
        self.status = {"state": "running"}
        for row in payload.get("history") or []:  # a resumed apply: the steps made before
            self._step(row, emit=False)
        self._emit({"type": "meta", "meta": self.meta, "reset": procedure in ("apply", "journal"),
                    "status": self.status, "steps": self.steps})

    def _sweep(self, kind: str, payload: dict[str, Any]) -> None:
        sweep = {"index": self.sweep_count, **payload}
        self.sweep_count += 1
        self.sweeps.append(sweep)
        self.sweep_steps.append(payload.get("step"))
        if payload.get("positions") is not None:
            self.positions = payload["positions"]
        if kind == "apply.sweep" and "step" in payload and not payload.get("verification") and payload.get("action") is not None:
            self._step(payload, emit=False)  # in-process apply: each step's sweep carries its figures
            sweep["step_row"] = True
        self._emit({"type": "sweep", "sweep": sweep, "sweep_count": self.sweep_count})
        if sweep.get("step_row"):
            self._emit({"type": "step", "step": self._last_step()})

    def _step(self, row: dict[str, Any], emit: bool = True) -> None:
        step = row.get("step")
        if not isinstance(step, int) or (self.steps["step"] and step <= self.steps["step"][-1]):
            return
        for key in self.steps:
            self.steps[key].append(row.get(key))
        if row.get("positions") is not None:
            self.positions = row["positions"]
        if emit:
            if self.sweeps and self.sweeps[-1].get("step") is None:
                self.sweeps[-1]["step"] = step  # a journal's sweep learns its step from the note after it
                self.sweep_steps[-1] = step
            self._emit({"type": "step", "step": self._last_step()})

    def _last_step(self) -> dict[str, Any]:
        return {key: values[-1] for key, values in self.steps.items()} | {"positions": self.positions}

    def _row(self, row: dict[str, Any]) -> None:
        kind = row.get("type")
        if kind == "episode":
            columns = self.episodes
        elif kind == "test":
            columns = self.tests
        else:
            return
        for key in columns:
            value = row.get(key)
            columns[key].append(float(value) if isinstance(value, bool) else value)
        self._emit({"type": "row", "row": {key: columns[key][-1] for key in columns} | {"type": kind}})

    def _unit(self, record: dict[str, Any]) -> None:
        self.units = [u for u in self.units if u.get("serial") != record.get("serial")] + [record]
        self._emit({"type": "unit", "unit": record})

    def _emit(self, event: dict[str, Any]) -> None:
        self.seq += 1
        self._events.append({"seq": self.seq, **event})
        self._lock.notify_all()

    # -- the server's side ----------------------------------------------------------------------
    def wake_streams(self) -> None:
        """Wake every stream waiting in ``events_after`` (the server is stopping)."""
        with self._lock:
            self._lock.notify_all()

    def snapshot(self) -> dict[str, Any]:
        """Everything the page needs at load (training rows strided to ``ROWS_SHOWN``)."""
        with self._lock:
            last = self.sweeps[-1] if self.sweeps else None
            return {"seq": self.seq, "meta": self.meta, "status": self.status,
                    "steps": {k: list(v) for k, v in self.steps.items()}, "positions": self.positions,
                    "sweep": last, "sweep_count": self.sweep_count,
                    "sweep_steps": list(self.sweep_steps),
                    "episodes": _strided(self.episodes), "tests": {k: list(v) for k, v in self.tests.items()},
                    "episodes_total": len(self.episodes["episode"]), "units": list(self.units),
                    "dropped": self.dropped}

    def sweep(self, index: int) -> dict[str, Any] | None:
        """Sweep ``index`` (0-based, in order of measurement), from memory or the loader."""
        with self._lock:
            kept = next((s for s in self.sweeps if s["index"] == index), None)
            step = self.sweep_steps[index] if 0 <= index < len(self.sweep_steps) else None
        if kept is not None and kept.get("trace") is not None:
            return kept
        if self.loader is not None and 0 <= index < self.sweep_count:
            loaded = self.loader(index)
            return None if loaded is None else clean({**loaded, "index": index, "step": step})
        return None

    def events_after(self, seq: int, timeout_s: float) -> list[dict[str, Any]] | None:
        """Page events numbered after ``seq`` (waiting up to ``timeout_s`` for one); None when the
        backlog no longer reaches back to ``seq`` (the client must load the state again)."""
        with self._lock:
            if self.seq <= seq:
                self._lock.wait(timeout_s)
            if not self._events or self.seq <= seq:
                return []
            if self._events[0]["seq"] > seq + 1:
                return None
            return [e for e in self._events if e["seq"] > seq]


def _strided(columns: dict[str, list]) -> dict[str, list]:
    n = len(next(iter(columns.values()), []))
    stride = max(1, math.ceil(n / ROWS_SHOWN))
    return {key: values[::stride] if stride > 1 else list(values) for key, values in columns.items()}
