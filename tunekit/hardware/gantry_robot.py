"""``gantry-robot``: one GRBL controller carrying one screwdriver from screw to screw.

The gantry has X and Y (mm, the head's place over the unit), a lift axis (``Z`` by default, mm, up
is +) and a rotary axis (``A`` by default, degrees) that turns the screwdriver. A move turns only
the screws whose delta is not zero, nearest next from where the head stands; for each one::

    G90 G0 Z0.000                 raise to clear_mm (when not already up)
    G90 G0 X40.000 Y20.000        travel over the screw
    G90 G0 Z-10.000               lower to engage_mm: the screwdriver sits in the screw head
    ?  ... <Idle|MPos:40.000,20.000,-10.000,1234.000>     read A before the turn
    G91 G0 A45.000                turn: delta * units_per_screw degrees
    ?  ... <Idle|MPos:40.000,20.000,-10.000,1279.000>     read A after it
    G90 G0 Z0.000                 raise

and a last poll once the head is up. The lines and the status polls are ``serial-robot``'s (it
is the GRBL client here, with one machine unit per unit and the axes X, Y, lift, rotary).

No controller reads a screw's position back: the positions are dead-reckoned
(``dead_reckoned = True``), each screw counted by the rotary axis's read-back after its turn minus
the one before it, so the count is as fine as GRBL's 0.001 degrees (``resolution()``). They start
at ``start_positions`` (or zero) and ``restore_positions`` sets them (a resumed apply, from its
journal). A fault or Ctrl-C stops the gantry as ``serial-robot`` does (feed hold, then reset) and
counts what the rotary axis turned up to there before raising, so the positions stay what the
last read-back says; when the link is gone too, the error names the screw that was being turned.
"""

from __future__ import annotations

import time

import numpy as np

from tunekit.hardware.base import Robot, RobotMove
from tunekit.hardware.errors import BenchConfigError, HardwareError, RobotError
from tunekit.hardware.params import GantryRobotParams, defaults
from tunekit.hardware.serial_robot import AXIS_LETTERS, SerialRobot

#: how close (mm) a read-back must be to where the head was sent before the screw is turned
ARRIVAL_MM = 0.01


_DEFAULTS = defaults(GantryRobotParams)


class GantryRobot(Robot):
    """One GRBL gantry with one screwdriver: travels to each screw, engages, turns, lifts; dead-reckoned."""

    dead_reckoned = True

    Params = GantryRobotParams
    check_params = GantryRobotParams.check_params  # builds the robot; on the model, so validation needs no import

    def __init__(
        self,
        url: str,
        screw_xy_mm: list[tuple[float, float]],
        screw_names: list[str] | None = _DEFAULTS["screw_names"],
        rotary_axis: str = _DEFAULTS["rotary_axis"],
        lift_axis: str = _DEFAULTS["lift_axis"],
        units_per_screw: float = _DEFAULTS["units_per_screw"],
        engage_mm: float = _DEFAULTS["engage_mm"],
        clear_mm: float = _DEFAULTS["clear_mm"],
        start_positions: list[float] | None = _DEFAULTS["start_positions"],
        travel_feed_mm_per_min: float | None = _DEFAULTS["travel_feed_mm_per_min"],
        turn_feed_deg_per_min: float | None = _DEFAULTS["turn_feed_deg_per_min"],
        baudrate: int = _DEFAULTS["baudrate"],
        timeout_s: float = _DEFAULTS["timeout_s"],
        motion_timeout_s: float = _DEFAULTS["motion_timeout_s"],
        poll_interval_s: float = _DEFAULTS["poll_interval_s"],
        startup_s: float = _DEFAULTS["startup_s"],
        home_timeout_s: float = _DEFAULTS["home_timeout_s"],
    ):
        rotary, lift = rotary_axis.upper(), lift_axis.upper()
        if rotary == lift or {rotary, lift} & {"X", "Y"} or not {rotary, lift} <= set(AXIS_LETTERS):
            raise BenchConfigError(f"gantry-robot: rotary_axis {rotary_axis!r} and lift_axis {lift_axis!r} must be two "
                                   f"different axes from {', '.join(AXIS_LETTERS[2:])} (X and Y carry the head)")
        xy = np.asarray(screw_xy_mm, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] == 0 or not np.all(np.isfinite(xy)):
            raise BenchConfigError(f"gantry-robot: screw_xy_mm needs one finite [x, y] per screw, mm, got {screw_xy_mm!r}")
        m = xy.shape[0]
        if screw_names is not None and len(screw_names) != m:
            raise BenchConfigError(f"gantry-robot: {len(screw_names)} screw_names for {m} screws in screw_xy_mm")
        if screw_names is not None and len(set(screw_names)) != m:
            raise BenchConfigError(f"gantry-robot: screw_names {screw_names} must be distinct")
        if not engage_mm < clear_mm:
            raise BenchConfigError(f"gantry-robot: engage_mm ({engage_mm:g}) must be below clear_mm ({clear_mm:g}): the "
                                   f"head lowers onto a screw and rises to travel ({lift} up is +)")
        self.url = url
        self.screw_xy_mm = xy
        self.num_screws = m
        self.screw_names = list(screw_names) if screw_names else [f"S{i + 1}" for i in range(m)]
        self.rotary_axis, self.lift_axis = rotary, lift
        self.units_per_screw = float(units_per_screw)
        self.engage_mm, self.clear_mm = float(engage_mm), float(clear_mm)
        self.travel_feed_mm_per_min, self.turn_feed_deg_per_min = travel_feed_mm_per_min, turn_feed_deg_per_min
        self.motion_timeout_s = motion_timeout_s
        # the GRBL client: machine units as they are, in the order X, Y, lift, rotary
        self.grbl = SerialRobot(url, axes=["X", "Y", lift, rotary], units_per_screw=1.0, baudrate=baudrate,
                                timeout_s=timeout_s, motion_timeout_s=motion_timeout_s, poll_interval_s=poll_interval_s,
                                startup_s=startup_s, home_timeout_s=home_timeout_s)
        self._positions = np.zeros(m)
        if start_positions is not None:
            self.restore_positions(start_positions)
        self.head: np.ndarray | None = None  # X, Y, lift, rotary last read back, machine units
        self._turning: tuple[int, float, float] | None = None  # (screw, its position, rotary) as a turn began

    # -- connection -----------------------------------------------------------------------------
    def connect(self) -> None:
        self.grbl.connect()
        self._read()

    def close(self) -> None:
        self.grbl.close()

    def describe(self) -> dict:
        return {"kind": "gantry-robot", "url": self.url, "screw_xy_mm": self.screw_xy_mm.tolist(),
                "rotary_axis": self.rotary_axis, "lift_axis": self.lift_axis, "units_per_screw": self.units_per_screw,
                "engage_mm": self.engage_mm, "clear_mm": self.clear_mm, "dead_reckoned": True,
                "positions": self._positions.tolist(), "banner": self.grbl.banner}

    # -- Robot ----------------------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        """``(m,)`` the counted positions (no controller can read a screw back)."""
        return self._positions.copy()

    def restore_positions(self, positions: np.ndarray) -> None:
        positions = np.asarray(positions, dtype=np.float64).reshape(-1)
        if positions.shape != (self.num_screws,) or not np.all(np.isfinite(positions)):
            raise BenchConfigError(f"gantry-robot: restore_positions needs {self.num_screws} finite positions "
                                   f"({', '.join(self.screw_names)}), got {positions.tolist()}")
        self._positions = positions.copy()

    def resolution(self) -> np.ndarray:
        """GRBL reports the rotary axis to 0.001 degrees: that over ``units_per_screw``."""
        return np.full(self.num_screws, 0.001 / self.units_per_screw)

    def plan(self, deltas: np.ndarray, from_xy=None) -> list[tuple[int, float]]:
        """``[(screw, degrees), ...]``: the screws to turn (non-zero at GRBL's 0.001), nearest next from ``from_xy``."""
        degrees = np.round(np.asarray(deltas, dtype=np.float64).reshape(-1) * self.units_per_screw, 3)
        left = [i for i in range(self.num_screws) if degrees[i] != 0.0]
        here = np.zeros(2) if from_xy is None else np.asarray(from_xy, dtype=np.float64)
        order = []
        while left:
            nearest = min(left, key=lambda i: float(np.hypot(*(self.screw_xy_mm[i] - here))))
            left.remove(nearest)
            order.append((nearest, float(degrees[nearest])))
            here = self.screw_xy_mm[nearest]
        return order

    def move_command(self, deltas: np.ndarray) -> str | None:
        """The G-code of a move, one screw's legs after another (``; `` between lines), or None."""
        lines = []
        for screw, degrees in self.plan(deltas, None if self.head is None else self.head[:2]):
            lines += [self._line("travel", self.lift_axis, self.clear_mm), self._xy_line(screw),
                      self._line("travel", self.lift_axis, self.engage_mm), self._turn_line(degrees)]
        return "; ".join(lines + [self._line("travel", self.lift_axis, self.clear_mm)]) if lines else None

    def move(self, deltas: np.ndarray) -> RobotMove:
        deltas = np.asarray(deltas, dtype=np.float64).reshape(-1)
        if deltas.shape != (self.num_screws,):
            raise RobotError(f"gantry {self.url}: a move needs {self.num_screws} deltas ({', '.join(self.screw_names)}), "
                             f"got {deltas.shape[0]}")
        start = time.perf_counter()
        head = self._read()
        plan = self.plan(deltas, head[:2])
        if not plan:
            return RobotMove(deltas, self.positions(), 0.0)
        try:
            for screw, degrees in plan:
                self._turn(screw, degrees)
            self._run([], "raising the screwdriver")
        except BaseException as exc:  # a fault or Ctrl-C: stop, then count what was turned
            self.grbl.stop()
            self._recount(exc)
            raise
        return RobotMove(deltas, self.positions(), time.perf_counter() - start)

    def home(self) -> np.ndarray:
        """GRBL's homing cycle (lift axis first); the screws do not turn, so their positions stay."""
        self.grbl.home()
        self._read()
        return self.positions()

    def unlock(self) -> None:
        """``$X``: clear an alarm lock (a person must have checked the unit first)."""
        self.grbl.unlock()

    def stop(self) -> None:
        """Feed hold, then soft reset, as ``serial-robot``. Never raises."""
        self.grbl.stop()

    # -- the legs of a move ---------------------------------------------------------------------
    def _turn(self, screw: int, degrees: float) -> None:
        x, y = self.screw_xy_mm[screw]
        name = self.screw_names[screw]
        lines = [self._xy_line(screw), self._line("travel", self.lift_axis, self.engage_mm)]
        if abs(self.head[2] - self.clear_mm) > ARRIVAL_MM:
            lines.insert(0, self._line("travel", self.lift_axis, self.clear_mm))
        before = self._run(lines, f"the way to {name}")
        if np.any(np.abs(before[:3] - [x, y, self.engage_mm]) > ARRIVAL_MM):
            raise RobotError(f"gantry {self.url}: sent to {name} (X{x:.3f} Y{y:.3f} {self.lift_axis}{self.engage_mm:.3f}) "
                             f"it reports X{before[0]:.3f} Y{before[1]:.3f} {self.lift_axis}{before[2]:.3f}; nothing "
                             "was turned")
        self._turning = (screw, self._positions[screw], before[3])
        after = self._run([self._turn_line(degrees)], f"turning {name}")
        self._count(after[3])
        self._turning = None
        self.grbl.command(self._line("travel", self.lift_axis, self.clear_mm))
        self.head = after.copy()
        self.head[2] = self.clear_mm  # planned, and the next leg only starts once it is done

    def _run(self, lines: list[str], what: str) -> np.ndarray:
        """Send ``lines`` (each answered ``ok`` when planned), wait until Idle; the machine position then."""
        for line in lines:
            self.grbl.command(line)
        self.head = self.grbl.wait_idle(self.motion_timeout_s, what=what)
        return self.head

    def _read(self) -> np.ndarray:
        self.head = self.grbl.positions()
        return self.head

    def _count(self, rotary_now: float) -> None:
        """The turning screw's position: where it stood plus what the rotary axis turned since (idempotent)."""
        screw, base, rotary_before = self._turning
        self._positions[screw] = base + (rotary_now - rotary_before) / self.units_per_screw

    def _recount(self, exc: BaseException) -> None:
        """After a stop mid-move: count the part of the turn under way, from the rotary axis's read-back."""
        if self._turning is None:
            return
        screw, base, _ = self._turning
        try:
            now = self.grbl.positions()
        except Exception:
            self._turning = None
            if isinstance(exc, HardwareError) and exc.args:
                exc.args = (f"{exc.args[0]}; {self.screw_names[screw]} was turning when the link failed: it stands "
                            f"somewhere between its counted {base:+.4f} and the move's end; check it before going on",)
                exc.resumable = False  # the count is lost: going on would act on a position that is not the real one
            return
        self.head = now
        self._count(now[3])
        self._turning = None

    def _line(self, kind: str, axis: str, value: float) -> str:
        return f"G90 {self._motion(kind)} {axis}{value:.3f}"

    def _xy_line(self, screw: int) -> str:
        x, y = self.screw_xy_mm[screw]
        return f"G90 {self._motion('travel')} X{x:.3f} Y{y:.3f}"

    def _turn_line(self, degrees: float) -> str:
        return f"G91 {self._motion('turn')} {self.rotary_axis}{degrees:.3f}"

    def _motion(self, kind: str) -> str:
        feed = self.travel_feed_mm_per_min if kind == "travel" else self.turn_feed_deg_per_min
        return "G0" if feed is None else f"G1 F{feed:g}"
