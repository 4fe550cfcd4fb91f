"""A fake GRBL 1.1 screw robot on a loopback socket (``socket://127.0.0.1:PORT`` for pyserial).

It behaves like a GRBL controller as far as ``serial-robot`` relies on it:

- a ``Grbl 1.1h ['$' for help]`` banner on connect and after a soft reset (Ctrl-X, 0x18);
- G-code lines answered ``ok`` once accepted into the planner (not when motion ends):
  ``G90``/``G91``, ``G0``/``G1`` with axis words (``G91 G0 X1.5 Y-2``), ``F``, ``G4 P0``;
- real-time bytes handled at once, outside the line stream: ``?`` status report
  (``<Idle|MPos:0.000,0.000,0.000,0.000|FS:0,0>``, states Idle, Run, Hold:0, Alarm, Home),
  ``!`` feed hold, ``~`` cycle start/resume, 0x18 soft reset;
- ``$H`` homing (moves every axis to 0, then ``ok``), ``$X`` alarm unlock, ``$$`` settings, ``$I``;
- soft limits: a target outside ``travel`` raises ``ALARM:2`` before anything moves; in the Alarm
  state every G-code line gets ``error:9`` until ``$X`` or ``$H``; a reset during motion raises
  ``ALARM:3``.

Motion is simulated in time: all axes of a move arrive together, at ``rate`` machine units per
second along the largest axis move. ``faults`` injects alarms, refusals, stalls and drops.
``GantryGrblServer`` is a gantry (X, Y, Z, A) whose one screwdriver turns the screw it sits in.
"""

from __future__ import annotations

import re
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from tunekit.hardware.loopback.faults import FaultSwitches
from tunekit.hardware.loopback.tcp import TcpServer

BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
_WORD = re.compile(r"([A-Z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")


@dataclass
class RobotFaults(FaultSwitches):
    """Fault-injection switches; each counter fires that many times.

    Attributes:
        alarm_during_move: the next move stops half way with ``ALARM:1`` (a hard limit switch).
        refuse_move: the next motion line is answered ``error:<refuse_code>`` and nothing moves.
        stall_move: the next move never finishes (state stays Run) until a feed hold or reset.
        drop_on_move: close the connection when the next motion line arrives (nothing moves).
        silent_move: accept the next motion line without answering ``ok`` (a lost reply).
    """

    INSTRUMENT = "robot"
    SWITCHES = ("alarm_during_move", "refuse_move", "stall_move", "drop_on_move", "silent_move")
    alarm_during_move: int = 0
    refuse_move: int = 0
    refuse_code: int = 20
    stall_move: int = 0
    drop_on_move: int = 0
    silent_move: int = 0


@dataclass
class _Segment:
    start: np.ndarray
    target: np.ndarray
    duration_s: float
    began: float | None = None
    stall: bool = False
    alarm_at: float | None = None  # fraction of the way at which ALARM:1 trips
    done: float = 0.0  # fraction of the way already travelled


class GrblServer(TcpServer):
    """The fake robot.

    Args:
        axes: axis letters, one per screw (``"XYZA"``).
        start: ``(m,)`` machine position at power-up, machine units.
        travel: ``(low, high)`` machine travel of every axis (soft limits), machine units.
        rate: axis speed, machine units per second.
        host: loopback address.
        port: TCP port (0: ephemeral).
        lifetime_s: stop by itself after this long.
    """

    name = "robot"

    def __init__(self, axes: str = "XYZA", start=None, travel: tuple[float, float] = (-600.0, 600.0),
                 rate: float = 7200.0, host: str = "127.0.0.1", port: int = 0, lifetime_s: float | None = None):
        super().__init__(host, port, lifetime_s)
        self.axes = axes.upper()
        m = len(self.axes)
        self.travel = (float(travel[0]), float(travel[1]))
        self.rate = float(rate)
        self.faults = RobotFaults()
        self.lines: deque[str] = deque(maxlen=200)
        self.stats = {"moves": 0, "status_reports": 0}
        self._motion_lock = threading.RLock()
        self._position = np.zeros(m) if start is None else np.asarray(start, dtype=np.float64).copy()
        if self._position.shape != (m,):
            raise ValueError(f"start must have {m} values, one per axis {self.axes}")
        self._queue: deque[_Segment] = deque()
        self._hold_since: float | None = None
        self.state = "Idle"
        self.alarm: int | None = None
        self.relative = False
        self._pending_alarm: list[int] = []

    # -- motion simulation ----------------------------------------------------------------------
    def _advance(self, now: float) -> None:
        """Bring the position up to ``now``: finish segments, start the next, trip alarms."""
        with self._motion_lock:
            if self._hold_since is not None:
                return
            while self._queue:
                seg = self._queue[0]
                if seg.began is None:
                    seg.began = now
                if seg.stall:
                    return
                fraction = 1.0 if seg.duration_s <= 0 else (now - seg.began) / seg.duration_s
                if seg.alarm_at is not None and fraction >= seg.alarm_at:
                    if self._go(seg, seg.alarm_at):
                        self._queue.clear()
                        self._raise_alarm(1)
                    return
                if fraction < 1.0:
                    self._go(seg, fraction)
                    return
                if not self._go(seg, 1.0):
                    return
                self._queue.popleft()
                if self._queue:
                    self._queue[0].began = seg.began + seg.duration_s
            if self.state in ("Run", "Home"):
                self.state = "Idle"

    def _go(self, seg: _Segment, fraction: float) -> bool:
        """Move along ``seg`` up to ``fraction`` of the way; False when ``travelled`` stopped it there (an alarm)."""
        stop = self.travelled(seg.start + (seg.target - seg.start) * seg.done,
                              seg.start + (seg.target - seg.start) * fraction)
        if stop is not None:
            fraction = seg.done + (fraction - seg.done) * stop
        self._position = seg.start + (seg.target - seg.start) * fraction
        seg.done = fraction
        if stop is not None:
            self._queue.clear()
            self._raise_alarm(1)
            return False
        return True

    def travelled(self, start: np.ndarray, end: np.ndarray) -> float | None:
        """Called for every piece of straight motion from ``start`` to ``end`` (machine units).

        None lets it happen; a fraction in [0, 1] is where the machine crashed (``ALARM:1``). The
        plain robot has nothing to hit; ``GantryGrblServer`` turns screws and crashes here.
        """
        return None

    def _raise_alarm(self, code: int) -> None:
        self.state = "Alarm"
        self.alarm = code
        self._pending_alarm.append(code)

    def machine_position(self) -> np.ndarray:
        """``(m,)`` machine position now, machine units."""
        with self._motion_lock:
            self._advance(time.monotonic())
            return self._position.copy()

    def place(self, position) -> None:
        """The axes stand at ``position`` (machine units) from now on: another unit was mounted, its
        screws where they are (the loopback's unit swap). Refused while a move is under way."""
        with self._motion_lock:
            self._advance(time.monotonic())
            if self._queue:
                raise RuntimeError("the robot is moving; a unit is swapped only while it stands still")
            self._position = np.asarray(position, dtype=np.float64).reshape(self._position.shape).copy()

    def _planned_end(self) -> np.ndarray:
        return self._queue[-1].target.copy() if self._queue else self._position.copy()

    def _queue_move(self, target: np.ndarray, stall: bool = False, alarm_at: float | None = None) -> None:
        start = self._planned_end()
        distance = float(np.max(np.abs(target - start))) if target.size else 0.0
        self._queue.append(_Segment(start, target, distance / self.rate, stall=stall, alarm_at=alarm_at))
        self.state = "Run"
        self.stats["moves"] += 1

    # -- real-time commands ---------------------------------------------------------------------
    def status_report(self) -> bytes:
        with self._motion_lock:
            position = self.machine_position()
            state = self.state
            if self._hold_since is not None:
                state = "Hold:0"
            feed = int(self.rate * 60) if state == "Run" else 0
            self.stats["status_reports"] += 1
        mpos = ",".join(f"{v:.3f}" for v in position)
        return f"<{state}|MPos:{mpos}|FS:{feed},0>\r\n".encode()

    def feed_hold(self) -> None:
        with self._motion_lock:
            self._advance(time.monotonic())
            if self._queue and self._hold_since is None:
                self._hold_since = time.monotonic()

    def cycle_start(self) -> None:
        with self._motion_lock:
            if self._hold_since is not None:
                held = time.monotonic() - self._hold_since
                self._hold_since = None
                if self._queue and self._queue[0].began is not None:
                    self._queue[0].began += held

    def soft_reset(self) -> bool:
        """Flush motion; a reset while moving (not held) loses position: ALARM:3."""
        with self._motion_lock:
            self._advance(time.monotonic())
            moving = bool(self._queue) and self._hold_since is None
            self._queue.clear()
            self._hold_since = None
            self.relative = False
            if moving:
                self._raise_alarm(3)
            elif self.state != "Alarm":
                self.state = "Idle"
            return moving

    # -- connection -----------------------------------------------------------------------------
    def handle(self, conn: socket.socket) -> None:
        conn.sendall(BANNER)
        line = bytearray()
        while not self.stopping:
            data = self.recv(conn)
            if data is None:
                return
            out = bytearray()
            for byte in data:
                ch = bytes([byte])
                if ch == b"?":
                    out += self.status_report()
                elif ch == b"!":
                    self.feed_hold()
                elif ch == b"~":
                    self.cycle_start()
                elif ch == b"\x18":
                    self.soft_reset()
                    line.clear()
                    out += self._alarms() + BANNER
                elif ch == b"\n":
                    text = line.decode("ascii", "replace").strip()
                    line.clear()
                    if text:
                        reply = self.execute(text)
                        if reply is None:
                            return  # fault: drop the connection
                        out += reply
                elif ch != b"\r":
                    line += ch
            with self._motion_lock:
                self._advance(time.monotonic())
                out += self._alarms()
            if out:
                conn.sendall(bytes(out))

    def _alarms(self) -> bytes:
        with self._motion_lock:
            pending, self._pending_alarm = self._pending_alarm, []
        return b"".join(f"ALARM:{code}\r\n".encode() for code in pending)

    def execute(self, text: str) -> bytes | None:
        """Reply to one line; None closes the connection (fault injection)."""
        self.lines.append(text)
        upper = text.upper().replace(" ", "")
        with self._motion_lock:
            self._advance(time.monotonic())
            if upper.startswith("$"):
                return self._system(upper)
            if self.state == "Alarm":
                return b"error:9\r\n"
            try:
                words = _WORD.findall(text.upper())
            except Exception:
                return b"error:1\r\n"
            if not words or "".join(f"{a}{b}" for a, b in words).replace("+", "") != upper.replace("+", ""):
                return b"error:1\r\n"
            g_codes = [float(v) for letter, v in words if letter == "G"]
            targets = {letter: float(v) for letter, v in words if letter in self.axes}
            unknown_axes = [letter for letter, _ in words if letter not in self.axes and letter not in "GFPNM"]
            if unknown_axes:
                return b"error:20\r\n"
            for g in g_codes:
                if g == 90:
                    self.relative = False
                elif g == 91:
                    self.relative = True
                elif g not in (0, 1, 4):
                    return b"error:20\r\n"
            if 4 in g_codes:
                return self._dwell()
            if not targets:
                return b"ok\r\n"
            return self._motion(targets)

    def _dwell(self) -> bytes:
        # G4 synchronises with the planner: its ok comes once motion has ended (bounded wait).
        end = time.monotonic() + 30.0
        while time.monotonic() < end and not self.stopping:
            with self._motion_lock:
                self._advance(time.monotonic())
                if not self._queue:
                    return b"ok\r\n"
            time.sleep(0.002)
        return b"ok\r\n"

    def _motion(self, targets: dict[str, float]) -> bytes | None:
        if self.faults.take("drop_on_move"):
            return None
        if self.faults.take("refuse_move"):
            return f"error:{self.faults.refuse_code}\r\n".encode()
        target = self._planned_end()
        for letter, value in targets.items():
            i = self.axes.index(letter)
            target[i] = target[i] + value if self.relative else value
        low, high = self.travel
        if np.any(target < low - 1e-9) or np.any(target > high + 1e-9):
            self._queue.clear()
            self._raise_alarm(2)
            return self._alarms() + b"ok\r\n"
        stall = self.faults.take("stall_move")
        alarm_at = 0.5 if self.faults.take("alarm_during_move") else None
        self._queue_move(target, stall=stall, alarm_at=alarm_at)
        if self.faults.take("silent_move"):
            return b""
        return b"ok\r\n"

    def _system(self, upper: str) -> bytes:
        if upper == "$X":
            self.state, self.alarm = "Idle", None
            return b"[MSG:Caution: Unlocked]\r\nok\r\n"
        if upper == "$H":
            self._queue.clear()
            self._hold_since = None
            self.alarm = None
            self.state = "Home"
            start = self._position.copy()
            duration = float(np.max(np.abs(start))) / self.rate if start.size else 0.0
            end = time.monotonic() + min(duration, 30.0)
            while time.monotonic() < end and not self.stopping:
                time.sleep(0.002)
            self._position = np.zeros_like(start)
            self.state = "Idle"
            return b"ok\r\n"
        if self.state == "Alarm":
            return b"error:9\r\n"
        if upper == "$$":
            low, high = self.travel
            lines = ["$20=1", "$22=1"]
            lines += [f"${110 + i}={self.rate * 60:.3f}" for i in range(len(self.axes))]
            lines += [f"${130 + i}={high - low:.3f}" for i in range(len(self.axes))]
            return ("\r\n".join(lines) + "\r\nok\r\n").encode()
        if upper == "$I":
            return b"[VER:1.1h.20190825:tunekit loopback]\r\n[OPT:V,15,128]\r\nok\r\n"
        return b"error:3\r\n"


class GantryGrblServer(GrblServer):
    """A fake GRBL gantry: axes X, Y (mm), Z (mm, up is +) and A (degrees), one screwdriver on A.

    The server knows where each screw's head is (``screw_xy_mm``). With Z at or below
    ``engage_mm`` (+0.01 mm) the screwdriver is down: turning A with XY within ``reach_mm`` of
    screw i turns screw i by the same angle; turning A anywhere else turns nothing; moving X or Y
    while it is down drags it across the unit, a crash (``ALARM:1``, motion stops there).

    Args:
        screw_xy_mm: ``(m, 2)`` XY position of each screw head, mm.
        engage_mm: Z at which the screwdriver sits in a screw head, mm.
        screw_start_deg: ``(m,)`` screw angles at power-up, degrees (machine units of A).
        reach_mm: how far from a screw's XY the screwdriver still engages it, mm.
        travel: ``(low, high)`` travel of every axis; the default lets A turn for ever.
        start: ``(4,)`` X, Y, Z, A at power-up (default 0: homed, Z up).
        rate, host, port, lifetime_s: as ``GrblServer``.
    """

    name = "gantry"
    Z_TOLERANCE_MM = 0.01

    def __init__(self, screw_xy_mm, engage_mm: float = -10.0, screw_start_deg=None, reach_mm: float = 0.05,
                 travel: tuple[float, float] = (-1e6, 1e6), start=None, rate: float = 7200.0, host: str = "127.0.0.1",
                 port: int = 0, lifetime_s: float | None = None):
        super().__init__(axes="XYZA", start=start, travel=travel, rate=rate, host=host, port=port, lifetime_s=lifetime_s)
        self.screw_xy_mm = np.asarray(screw_xy_mm, dtype=np.float64).reshape(-1, 2)
        m = self.screw_xy_mm.shape[0]
        self.engage_mm = float(engage_mm)
        self.reach_mm = float(reach_mm)
        self._angles = np.zeros(m) if screw_start_deg is None else np.asarray(screw_start_deg, dtype=np.float64).copy()
        if self._angles.shape != (m,):
            raise ValueError(f"screw_start_deg must have {m} values, one per screw")
        self.stats["crashes"] = 0

    def screw_angles(self) -> np.ndarray:
        """``(m,)`` each screw's angle now, degrees."""
        with self._motion_lock:
            self._advance(time.monotonic())
            return self._angles.copy()

    def engaged_screw(self, position: np.ndarray) -> int | None:
        """The screw the screwdriver sits in at ``position`` (X, Y, Z, A), or None."""
        if position[2] > self.engage_mm + self.Z_TOLERANCE_MM:
            return None
        distance = np.hypot(*(self.screw_xy_mm - position[:2]).T)
        i = int(np.argmin(distance)) if distance.size else -1
        return i if i >= 0 and distance[i] <= self.reach_mm else None

    def travelled(self, start: np.ndarray, end: np.ndarray) -> float | None:
        # the piece is a straight line, so the part of it with the screwdriver down is one interval
        z_top = self.engage_mm + self.Z_TOLERANCE_MM
        z0, z1 = start[2], end[2]
        if z0 > z_top and z1 > z_top:
            return None
        if z0 == z1:
            t0, t1 = 0.0, 1.0
        elif z1 < z0:  # going down: down from where it crosses z_top
            t0, t1 = max(0.0, (z_top - z0) / (z1 - z0)), 1.0
        else:  # going up: down until it crosses z_top
            t0, t1 = 0.0, min(1.0, (z_top - z0) / (z1 - z0))
        if t1 <= t0:
            return None
        if np.any(np.abs(end[:2] - start[:2]) > 1e-9):
            self.stats["crashes"] += 1
            return t0
        screw = self.engaged_screw(start + (end - start) * t0)
        if screw is not None:
            self._angles[screw] += (end[3] - start[3]) * (t1 - t0)
        return None
