"""``bench``: a VNA and a screw robot behind a safety layer and a journal; a filter model with one unit.

Recipe / bench file::

    [hardware]
    kind = "bench"
    max_move = 0.25              # normalised screw units per screw per step
    screw_low = -3.0             # soft limits (one value, or one per screw)
    screw_high = 3.0
    [hardware.vna]
    kind = "scpi-vna"
    resource = "TCPIP::127.0.0.1::5025::SOCKET"
    dialect = "rohde-schwarz"
    [hardware.robot]
    kind = "serial-robot"
    url = "socket://127.0.0.1:5026"
    axes = ["X", "Y"]

Safety is enforced here, whatever the agent (or a transfer mapping) asks: each screw moves at most
``max_move`` per move and never leaves ``[screw_low, screw_high]`` (``on_limit = "clip"`` cuts the
move at the limit and records which screws were cut; ``"stop"`` refuses the move with
``SoftLimitError``). NaN or infinite moves are refused. ``dry_run`` records and prints the moves but
sends none. Ctrl-C during a move sends a feed hold and flushes the robot's plan before re-raising.
Every move, measurement and fault goes to the journal (``tunekit.hardware.journal``) as it happens.

A move is made or refused with a reason, never dropped: positions and moves are compared to within
``move_tolerance`` (the robot's resolution, e.g. 0.001 degree on a GRBL, plus float32 rounding of
the policy's arithmetic), the robot's read-back after a move must land where the move was sent
(``RobotError`` otherwise), and a policy step wider than ``max_move`` is split into several moves
(``wide_steps = "split"``, each journaled) or refused before the first move (``"refuse"``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, Spec, Sweep
from tunekit.filters.export import write_touchstone
from tunekit.hardware.base import HardwareBackend, Robot, Vna, VnaSweep
from tunekit.hardware.errors import BenchConfigError, HardwareError, RobotError, SoftLimitError
from tunekit.hardware.journal import Journal
from tunekit.hardware.params import BenchParams, Fixture, RobotTable, VnaTable, defaults  # noqa: F401  (re-exported)

TOLERANCE = 1e-9
#: float32 rounding of a screw position the policy computes (|z| <= a few units): a few ulps of 4.0
FLOAT32_SLACK = 4 * float(np.finfo(np.float32).eps) * 4.0
#: after a reconnect or on resume, the robot's screws may differ this much (normalised units) from
#: where the journal left them
POSITION_TOLERANCE = 0.01


_DEFAULTS = defaults(BenchParams)


def build_part(table: dict[str, Any], role: str):
    from tunekit.plugins import registry

    table = dict(table)
    component = registry("hardware").get(table.pop("kind"))
    return component.build(table)


class Bench(HardwareBackend):
    """A VNA and a screw robot behind soft limits, a maximum move per step and a journal."""

    Params = BenchParams

    def __init__(
        self,
        vna: dict[str, Any] | Vna,
        robot: dict[str, Any] | Robot,
        screw_low: float | list[float] = _DEFAULTS["screw_low"],
        screw_high: float | list[float] = _DEFAULTS["screw_high"],
        max_move: float | list[float] = _DEFAULTS["max_move"],
        on_limit: str = _DEFAULTS["on_limit"],
        wide_steps: str = _DEFAULTS["wide_steps"],
        passband_mhz: tuple[float, float] | None = _DEFAULTS["passband_mhz"],
        return_loss_db: float | None = _DEFAULTS["return_loss_db"],
        insertion_loss_db: float | None = _DEFAULTS["insertion_loss_db"],
        dry_run: bool = _DEFAULTS["dry_run"],
        journal: str | None = _DEFAULTS["journal"],
        fsync: bool = _DEFAULTS["fsync"],
        touchstone: bool = _DEFAULTS["touchstone"],
        fixture: Fixture | dict | None = _DEFAULTS["fixture"],
    ):
        self.vna: Vna = vna if isinstance(vna, Vna) else build_part(vna, "vna")
        self.robot: Robot = robot if isinstance(robot, Robot) else build_part(robot, "robot")
        m = self.robot.num_screws
        self.num_screws = m
        self.screw_names = list(self.robot.screw_names)
        self.screw_low = _per_screw(screw_low, m, "screw_low")
        self.screw_high = _per_screw(screw_high, m, "screw_high")
        self.max_move = _per_screw(max_move, m, "max_move")
        if np.any(self.screw_high <= self.screw_low):
            raise BenchConfigError(f"bench: screw_high {self.screw_high.tolist()} must exceed screw_low {self.screw_low.tolist()}")
        if np.any(self.max_move <= 0):
            raise BenchConfigError(f"bench: max_move {self.max_move.tolist()} must be > 0")
        if np.any(self.max_move > self.screw_high - self.screw_low):
            raise BenchConfigError(f"bench: max_move {self.max_move.tolist()} is larger than the span between the soft "
                                   f"limits {self.screw_low.tolist()} .. {self.screw_high.tolist()}; one step could cross it")
        travel = self.robot.limits()
        if travel is not None:
            low, high = (np.asarray(t, dtype=np.float64) for t in travel)
            outside = (self.screw_low < low - TOLERANCE) | (self.screw_high > high + TOLERANCE)
            if np.any(outside):
                names = ", ".join(f"{n} [{a:g}, {b:g}] outside travel [{c:g}, {d:g}]" for n, a, b, c, d, o in
                                  zip(self.screw_names, self.screw_low, self.screw_high, low, high, outside) if o)
                raise BenchConfigError(f"bench: the soft limits must lie within the robot's travel: {names}")
        self.on_limit = on_limit
        self.wide_steps = wide_steps
        #: moves and positions closer than this are the same (normalised units, per screw)
        self.move_tolerance = np.asarray(self.robot.resolution(), dtype=np.float64).reshape(m) + FLOAT32_SLACK
        self.spec_values = {"passband_mhz": passband_mhz, "return_loss_db": return_loss_db,
                            "insertion_loss_db": insertion_loss_db}
        self.dry_run = dry_run
        self.journal_folder = journal
        self.fsync = fsync
        self.touchstone_files = touchstone
        if isinstance(fixture, dict):
            fixture = Fixture(**fixture)
        self.fixture: dict | None = None if fixture is None else fixture.model_dump()
        self.journal: Journal | None = None
        self.spec: Spec | None = None
        self.on_move: Callable[[dict], None] | None = None  # e.g. print dry-run moves
        self.last_move: dict[str, Any] | None = None
        self._positions: np.ndarray | None = None
        self._dry_positions: np.ndarray | None = None
        self.connected = False
        self.timings_s: dict[str, float] = {}

    # -- life -----------------------------------------------------------------------------------
    def resolve_spec(self, fallback: Spec | None = None) -> Spec | None:
        """The bench's spec: its own values, else ``fallback``'s (the trained filter's)."""
        v = self.spec_values
        if v["passband_mhz"] is None and fallback is None:
            self.spec = None
        elif v["passband_mhz"] is None:
            self.spec = Spec(fallback.passband_mhz, v["return_loss_db"] or fallback.return_loss_db,
                             v["insertion_loss_db"] if v["insertion_loss_db"] is not None else fallback.insertion_loss_db,
                             fallback.rejection)
        else:
            self.spec = Spec(tuple(v["passband_mhz"]), v["return_loss_db"] or 20.0, v["insertion_loss_db"])
        return self.spec

    def connect(self, journal: str | Path | None = None) -> None:
        """Connect both instruments, open the journal and record the session."""
        if journal is not None:
            self.journal_folder = str(journal)
        if self.journal is None and self.journal_folder:
            self.journal = Journal(self.journal_folder, fsync=self.fsync, screw_names=self.screw_names)
        try:
            self.robot.connect()
            self._positions = self.robot.positions()
            self.vna.connect()
        except HardwareError as exc:
            self._fault(exc, "connect")
            raise
        self._dry_positions = self._positions.copy()
        self.connected = True
        if self.journal is not None:
            from tunekit.data.dataset import spec_to_dict

            self.journal.record(
                "session", format="tunekit-bench-journal", format_version=1, resumed=self.journal.resumed,
                screw_names=self.screw_names, screw_low=self.screw_low, screw_high=self.screw_high,
                max_move=self.max_move, on_limit=self.on_limit, wide_steps=self.wide_steps,
                move_tolerance=self.move_tolerance, dry_run=self.dry_run, fixture=self.fixture,
                spec=spec_to_dict(self.spec), vna=self.vna.describe(), robot=self.robot.describe(),
                positions=self._positions,
            )

    def reconnect(self) -> None:
        """Reconnect both instruments after a fault (resume); the journal goes on.

        Raises:
            BenchConfigError: the robot reports other positions than before the fault.
        """
        before = None if self._positions is None else [self._positions.copy()]
        for part in (self.vna, self.robot):
            try:
                part.close()
            except Exception:
                pass
        self.connected = False
        self.connect()
        if not self.dry_run:
            self.check_positions(before, "reconnect")

    def check_positions(self, expected: list[np.ndarray] | None, where: str) -> None:
        """Stop when the robot stands at none of ``expected`` (where the journal left it; two after an unfinished move).

        A bench restart, a re-homing or a hand on a screw moves the unit behind the journal's back;
        a policy going on from there would act on positions that are not the real ones.

        Raises:
            BenchConfigError: naming each screw, its expected and its reported position.
        """
        if expected is None or self._positions is None:
            return
        now = self._positions
        candidates = [np.asarray(e, dtype=np.float64) for e in expected]
        if any(c.shape != now.shape for c in candidates):
            raise BenchConfigError(f"{where}: the journal has {candidates[0].size} screw positions, this bench {now.size} screws")
        if any(np.all(np.abs(now - c) <= POSITION_TOLERANCE) for c in candidates):
            return
        expected = candidates[-1]
        off = np.abs(now - expected) > POSITION_TOLERANCE
        if np.any(off):
            names = ", ".join(f"{n}: journal {a:+.3f}, robot {b:+.3f}"
                              for n, a, b, o in zip(self.screw_names, expected, now, off) if o)
            error = BenchConfigError(
                f"{where}: the robot reports other screw positions than the journal's last ones ({names}; tolerance "
                f"{POSITION_TOLERANCE:g}). The bench was restarted, re-homed or moved by hand; check the unit and "
                "start a new apply (a new --out) rather than resuming"
            )
            error.resumable = False
            self._fault(error, where, positions=expected, reported=now)  # the journal keeps its own positions
            raise error

    def restore_positions(self, expected: list[np.ndarray] | None, where: str) -> None:
        """A dead-reckoned robot (a gantry) takes the positions where the journal left the screws.

        Raises:
            BenchConfigError: the journal holds no positions, or it ends inside a move (which screws
                turned before the stop is unknown to a robot that cannot read them back).
        """
        if expected is None:
            raise BenchConfigError(f"{where}: the journal holds no screw positions to restore the robot's count from")
        if len(expected) > 1:
            error = BenchConfigError(
                f"{where}: the journal ends inside a move (a 'moving' record without its 'move'), and this robot counts its "
                "screws instead of reading them back, so which screws turned before the stop is unknown. Measure the "
                "screws (or re-identify the unit) and start a new apply with the robot's start_positions set to them")
            error.resumable = False
            self._fault(error, where, positions=expected[0])
            raise error
        self.robot.restore_positions(np.asarray(expected[0], dtype=np.float64))
        self._positions = self.robot.positions()
        self._dry_positions = self._positions.copy()
        if self.journal is not None:
            self.journal.record("note", text="positions restored from the journal (dead-reckoned robot)",
                                positions=self._positions)

    def close(self) -> None:
        for part in (self.vna, self.robot):
            try:
                part.close()
            except Exception:
                pass
        if self.journal is not None:
            self.journal.close()
            self.journal = None
        self.connected = False

    # -- HardwareBackend ------------------------------------------------------------------------
    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        return self.screw_low.copy(), self.screw_high.copy()

    def positions(self) -> np.ndarray:
        """``(m,)`` the robot's positions (in a dry run: where the moves would have taken it)."""
        if self.dry_run:
            return self._dry_positions.copy()
        try:
            self._positions = self.robot.positions()
        except HardwareError as exc:
            self._fault(exc, "positions")
            raise
        return self._positions.copy()

    def last_positions(self) -> np.ndarray:
        """The positions last read, without asking the robot."""
        return (self._dry_positions if self.dry_run else self._positions).copy()

    def safe_move(self, requested: np.ndarray, before: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The move the safety layer allows: ``(applied, limited)``, both ``(m,)``.

        Raises:
            SoftLimitError: a NaN/inf move, or (``on_limit = "stop"``) a move past a soft limit.
        """
        requested = np.asarray(requested, dtype=np.float64).reshape(-1)
        if requested.shape != (self.num_screws,):
            raise SoftLimitError(f"bench: a move needs {self.num_screws} values ({', '.join(self.screw_names)}), got {requested.shape[0]}")
        if not np.all(np.isfinite(requested)):
            bad = [n for n, v in zip(self.screw_names, requested) if not np.isfinite(v)]
            raise SoftLimitError(f"bench: refused a move with non-finite values for screw(s) {', '.join(bad)}: "
                                 f"{requested.tolist()}; nothing moved")
        applied = np.clip(requested, -self.max_move, self.max_move)
        # a move over max_move by no more than the tolerance (float32 arithmetic against the robot's
        # read-back) is the full step, cut to max_move without being reported as limited
        limited = np.abs(applied - requested) > self.move_tolerance
        target = before + applied
        # a screw already outside its range (placed by hand) may only move back towards it
        low = np.minimum(self.screw_low, before)
        high = np.maximum(self.screw_high, before)
        outside = (target < low - self.move_tolerance) | (target > high + self.move_tolerance)
        if outside.any() and self.on_limit == "stop":
            listed = ", ".join(f"{n} to {t:+.3f} (limits [{lo:g}, {hi:g}])" for n, t, lo, hi, o in
                               zip(self.screw_names, target, self.screw_low, self.screw_high, outside) if o)
            raise SoftLimitError(f"bench: refused a move past the soft limits ({listed}); on_limit = 'stop', so "
                                 "nothing moved")
        target = np.clip(target, low, high)
        applied = target - before
        return applied, limited | outside

    def move(self, deltas: np.ndarray) -> dict[str, Any]:
        """Move by ``deltas`` (``(m,)`` normalised) within the safety limits; the journal record."""
        start = time.perf_counter()
        requested = np.asarray(deltas, dtype=np.float64).reshape(-1)
        before = self.last_positions() if self.dry_run else self.positions()
        self.timings_s["positions"] = time.perf_counter() - start
        try:
            applied, limited = self.safe_move(requested, before)
        except SoftLimitError as exc:
            self._fault(exc, "move", positions=before)
            raise
        command = self.robot.move_command(applied) if hasattr(self.robot, "move_command") else None
        if self.dry_run:
            self._dry_positions = before + applied
            after, moved_s = self._dry_positions.copy(), 0.0
        elif np.all(np.abs(applied) < self.move_tolerance):
            after, moved_s = before, 0.0
        else:
            if self.journal is not None:
                self.journal.record("moving", before=before, target=before + applied)
            try:
                result = self.robot.move(applied)
            except KeyboardInterrupt:
                self.stop(reason="interrupt")
                raise
            except HardwareError as exc:
                self._stop_quietly()
                self._fault(exc, "move", positions=self._read_quietly(before), requested=requested, applied=applied)
                raise
            after, moved_s = result.positions, result.duration_s
            self._positions = after
            self._check_arrival(before, applied, after, command)
        record = {"requested": requested, "applied": applied, "made": after - before, "before": before, "after": after,
                  "limited": limited, "dry_run": self.dry_run, "duration_s": moved_s, "command": command}
        if self.journal is not None:
            record = self.journal.record("move", **record)
        self.last_move = record
        if self.on_move is not None:
            self.on_move(record)
        self.timings_s["move"] = time.perf_counter() - start
        self.timings_s["robot"] = moved_s
        self.timings_s["move_record"] = self.journal.timings_s["record"] if self.journal is not None else 0.0
        return record

    def _check_arrival(self, before: np.ndarray, applied: np.ndarray, after: np.ndarray, command) -> None:
        """The robot must stand where the move was sent, to within its resolution (twice: the move
        and the read-back are each rounded to it); a move the robot did not make is never passed on."""
        off = np.abs(after - (before + applied)) > 2 * self.move_tolerance
        if np.any(off):
            listed = ", ".join(f"{n}: sent {a:+.6f} from {b:+.6f}, robot at {c:+.6f}"
                               for n, a, b, c, o in zip(self.screw_names, applied, before, after, off) if o)
            error = RobotError(f"bench: the robot did not make the move {command or ''} ({listed}; tolerance "
                               f"{2 * float(self.move_tolerance.max()):.2g}); check the axis mapping, units_per_screw and the "
                               "mechanics before resuming")
            self._fault(error, "move", positions=after, applied=applied)
            raise error

    def moves_for(self, delta: np.ndarray) -> list[np.ndarray]:
        """``delta`` (``(m,)``) as the moves the bench makes for it: one move, or (``wide_steps = "split"``)
        ``ceil(max|delta| / max_move)`` equal moves of at most ``max_move`` each.

        Raises:
            SoftLimitError: the step is wider than ``max_move`` and ``wide_steps = "refuse"``.
        """
        delta = np.asarray(delta, dtype=np.float64).reshape(-1)
        over = np.abs(delta) > self.max_move + self.move_tolerance
        if not np.any(over):
            return [delta]
        if self.wide_steps == "refuse":
            listed = ", ".join(f"{n} {d:+.4f} (max_move {mm:g})" for n, d, mm, o in
                               zip(self.screw_names, delta, self.max_move, over) if o)
            raise SoftLimitError(f"bench: refused a step wider than max_move ({listed}); wide_steps = 'refuse', so nothing "
                                 "moved. Raise max_move or set wide_steps = \"split\"")
        pieces = int(np.ceil(np.max(np.abs(delta) / self.max_move) - 1e-9))
        return [delta / pieces] * pieces

    def measure(self) -> VnaSweep:
        """One sweep at the current positions, journaled (with a Touchstone snapshot)."""
        start = time.perf_counter()
        positions = self.last_positions()
        try:
            sweep = self.vna.measure()
        except KeyboardInterrupt:
            raise
        except HardwareError as exc:
            self._fault(exc, "measure", positions=positions)
            raise
        if self.journal is not None:
            fields: dict[str, Any] = {"positions": positions, "points": int(sweep.frequencies_mhz.shape[0]),
                                      "start_mhz": float(sweep.frequencies_mhz[0]), "stop_mhz": float(sweep.frequencies_mhz[-1]),
                                      "timings_s": sweep.timings_s, "attempts": sweep.attempts}
            torch_sweep = self.as_sweep(sweep)
            if self.spec is not None:
                fields["worst_return_loss_db"] = float(self.spec.worst_return_loss_db(torch_sweep)[0])
                fields["margin_db"] = float(self.spec.margin_db(torch_sweep)[0])
            if self.touchstone_files:
                written = write_touchstone(torch_sweep, self.journal.touchstone_stem(), positions=positions,
                                           screw_names=self.journal.screw_names,
                                           comment=f"tunekit journal seq {self.journal.seq + 1}")
                fields["touchstone"] = written.relative_to(self.journal.folder).as_posix()
            self.journal.record("measure", **fields)
        self.timings_s["measure"] = time.perf_counter() - start
        self.timings_s["vna"] = sweep.timings_s.get("total", 0.0)
        return sweep

    def home(self) -> np.ndarray:
        if self.dry_run:
            self._dry_positions = np.zeros(self.num_screws)
            return self._dry_positions.copy()
        try:
            self._positions = self.robot.home()
        except HardwareError as exc:
            self._stop_quietly()
            self._fault(exc, "home")
            raise
        if self.journal is not None:
            self.journal.record("note", text="homed", positions=self._positions)
        return self._positions.copy()

    def stop(self, reason: str = "request") -> None:
        """Stop motion now (feed hold, flush); never raises."""
        self._stop_quietly()
        if self.journal is not None:
            try:
                self.journal.record("stop", reason=reason, positions=self._read_quietly(self._positions))
            except Exception:
                pass

    # -- helpers --------------------------------------------------------------------------------
    def as_sweep(self, sweep: VnaSweep, dtype: torch.dtype = torch.float64) -> Sweep:
        """A batch-1 ``tunekit.filters.Sweep`` of a VNA sweep."""
        complex_dtype = torch.complex128 if dtype == torch.float64 else torch.complex64
        f = torch.as_tensor(sweep.frequencies_mhz, dtype=dtype)
        s11 = torch.as_tensor(sweep.s11, dtype=complex_dtype)[None]
        s21 = None if sweep.s21 is None else torch.as_tensor(sweep.s21, dtype=complex_dtype)[None]
        return Sweep(f, s11, s21)

    def _stop_quietly(self) -> None:
        if not self.dry_run:
            try:
                self.robot.stop()
            except Exception:
                pass

    def _read_quietly(self, fallback):
        try:
            return self.robot.positions()
        except Exception:
            return fallback

    def _fault(self, exc: Exception, during: str, positions=None, **fields) -> None:
        if self.journal is None:
            return
        try:
            self.journal.record("fault", error=type(exc).__name__, message=str(exc), during=during,
                                positions=positions if positions is not None else self._positions,
                                resumable=bool(getattr(exc, "resumable", True)), **fields)
        except Exception:
            pass

    def filter_model(self, spec: Spec | None = None, dtype: torch.dtype = torch.float32, reset_to: str = "current",
                     device: str | torch.device = "cpu") -> "BenchFilterModel":
        """This bench as a ``FilterModel`` with one unit (see ``BenchFilterModel``)."""
        return BenchFilterModel(self, spec=spec, dtype=dtype, reset_to=reset_to, device=device)


def _per_screw(value, m: int, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise BenchConfigError(f"bench: {name} must be a number or a list of numbers, got {value!r}") from None
    if not np.all(np.isfinite(array)):
        # an infinite limit or move switches the safety layer off; NaN compares false and would too
        raise BenchConfigError(f"bench: {name} = {array.tolist()} must be finite numbers")
    if array.ndim == 0:
        return np.full(m, float(array))
    if array.shape != (m,):
        raise BenchConfigError(f"bench: {name} needs one value or {m} (one per screw), got {array.tolist()}")
    return array.copy()


class BenchFilterModel(FilterModel):
    """A bench seen as a filter model: one unit; ``measure`` moves the screws there, then sweeps.

    ``measure(screws)`` takes *absolute* positions in the env's frame and moves the robot by the
    difference from where it is, through the bench's safety layer. An environment reset asks for a
    random start far from the current position; ``reset_to`` decides what happens then:

    - ``"current"`` (tunekit apply): the unit is tuned from where it stands. The first call (and the
      first after ``anchor_next()``) re-anchors the env's frame on the robot (an offset) instead of
      moving, so the policy sees the unit as it is; observations carry only the sweep and the moves
      since the episode start, which the offset does not change. Every later call moves the robot
      by the difference: one move, or several when it is wider than ``max_move``
      (``Bench.moves_for``); nothing the env asks for is dropped.
    - ``"target"``: drive to the asked position in safe steps of at most ``max_move``, each one
      journaled (the paper's test protocol of random starts).

    Args:
        bench: a connected ``Bench``.
        spec: the spec (default: the bench's resolved spec).
        dtype: float dtype of the sweeps returned (complex of the same precision).
        reset_to: ``current`` or ``target`` (above).
        device: torch device of the tensors returned.
    """

    def __init__(self, bench: Bench, spec: Spec | None = None, dtype: torch.dtype = torch.float32,
                 reset_to: str = "current", device: str | torch.device = "cpu"):
        if reset_to not in ("current", "target"):
            raise BenchConfigError(f"bench filter model: reset_to must be 'current' or 'target', got {reset_to!r}")
        if not bench.connected:
            raise BenchConfigError("bench filter model: connect the bench first (bench.connect())")
        self.bench = bench
        self.device = torch.device(device)
        self.dtype = dtype
        self.reset_to = reset_to
        self.spec = spec or bench.spec
        if self.spec is None:
            raise BenchConfigError("bench: no spec; give passband_mhz and return_loss_db in [hardware], or apply a run "
                                   "whose filter has one")
        self.num_screws = bench.num_screws
        self.screw_names = list(bench.screw_names)
        self.screw_low = torch.as_tensor(bench.screw_low, dtype=dtype, device=self.device)
        self.screw_high = torch.as_tensor(bench.screw_high, dtype=dtype, device=self.device)
        self.frequencies_mhz = torch.as_tensor(bench.vna.frequencies_mhz, dtype=dtype, device=self.device)
        self.offset = np.zeros(self.num_screws)  # robot position = env screws + offset
        self.last_sweep: VnaSweep | None = None
        self.last_moves: list[dict[str, Any]] = []  # the moves the last measure() made (several for a split step)
        self.measurements = 0
        self._anchor_pending = reset_to == "current"

    def anchor_next(self) -> None:
        """Take the next ``measure`` call's positions as where the robot stands (an episode start)."""
        self._anchor_pending = True

    def units(self, seeds) -> TensorDict:
        seeds = torch.as_tensor(seeds, dtype=torch.int64).reshape(-1)
        if seeds.numel() != 1:
            raise TunekitError(f"a bench holds one unit; it was asked for {seeds.numel()} (set env.num_envs = 1, "
                               "eval.num_envs = 1 and env.randomize_units = false for hardware: training over "
                               "units, the default, draws many simulated units)")
        return TensorDict({"seed": seeds.to(self.device)}, batch_size=[1], device=self.device)

    def env_positions(self) -> np.ndarray:
        return self.bench.last_positions() - self.offset

    def measure(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        screws = torch.as_tensor(screws)
        if screws.ndim != 2 or tuple(screws.shape) != (1, self.num_screws):
            raise TunekitError(f"bench: screw positions must be (1, {self.num_screws}) (one unit), got {tuple(screws.shape)}")
        target = screws[0].detach().cpu().double().numpy() + self.offset
        here = self.bench.last_positions()
        delta = target - here
        self.last_moves = []
        if self._anchor_pending and self.reset_to == "current":
            self._anchor_pending = False
            self.offset = here - screws[0].detach().cpu().double().numpy()
            if self.bench.journal is not None:
                self.bench.journal.record("note", text="episode starts at the current positions",
                                          positions=here, env_positions=screws[0], offset=self.offset)
        elif self._anchor_pending or (self.reset_to == "target" and np.any(np.abs(delta) > self.bench.max_move
                                                                          + self.bench.move_tolerance)):
            self._anchor_pending = False
            self._drive(target)
        elif np.any(np.abs(delta) > self.bench.move_tolerance):
            moves = self.bench.moves_for(delta)
            if len(moves) > 1 and self.bench.journal is not None:
                self.bench.journal.record("note", text=f"step split into {len(moves)} moves of at most max_move",
                                          step=delta, max_move=self.bench.max_move)
            for move in moves:
                self.last_moves.append(self.bench.move(move))
        sweep = self.bench.measure()
        self.last_sweep = sweep
        self.measurements += 1
        out = self.bench.as_sweep(sweep, torch.float64)
        complex_dtype = torch.complex128 if self.dtype == torch.float64 else torch.complex64
        return Sweep(self.frequencies_mhz, out.s11.to(complex_dtype).to(self.device),
                     None if out.s21 is None else out.s21.to(complex_dtype).to(self.device))

    def _drive(self, target: np.ndarray, max_steps: int = 1000) -> None:
        """Move to ``target`` in steps of at most ``max_move``; done when there, when held at a soft
        limit, or when a move no longer brings the screws closer (the robot's resolution: a GRBL
        reports positions to 0.001 machine units, which no finer move can improve on)."""
        remaining = np.inf
        for _ in range(max_steps):
            delta = target - self.bench.last_positions()
            distance = float(np.max(np.abs(delta)))
            if np.all(np.abs(delta) <= self.bench.move_tolerance) or distance >= remaining:
                return
            remaining = distance
            record = self.bench.move(np.clip(delta, -self.bench.max_move, self.bench.max_move))
            if np.all(np.abs(record["applied"]) < TOLERANCE):
                return  # held at a soft limit
        raise HardwareError(f"bench: could not reach {target.tolist()} within {max_steps} moves")
