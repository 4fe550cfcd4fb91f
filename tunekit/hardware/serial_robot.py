"""``serial-robot``: a screw robot driven by GRBL-style G-code over pyserial.

One axis per screw. A move of ``deltas`` (normalised screw units) is one line::

    G91 G0 X45.000 Y-22.500          (machine units = deltas * units_per_screw)

answered ``ok`` when GRBL has planned it (``start_move``); motion complete is then seen by polling
the real-time status report (``?`` -> ``<Run|MPos:...>`` ... ``<Idle|MPos:...>``, ``wait_idle``). The connection is a pyserial
URL (``serial_for_url``): a port (``/dev/ttyUSB0``, ``COM3``) or ``socket://127.0.0.1:PORT`` (the
loopback robot, a serial-to-TCP bridge), ``rfc2217://`` ...

Faults: ``ALARM:n`` (seen in any reply, or an ``Alarm`` state in a status report) raises
``RobotAlarmError`` naming the alarm; ``error:n`` raises ``RobotRefusedError`` (nothing moved); no
reply or a move that does not end within ``motion_timeout_s`` raises ``RobotTimeoutError`` *after*
stopping the robot (feed hold ``!``, then soft reset to flush the plan). ``stop()`` is what Ctrl-C
calls: ``!`` first, since a reset while moving loses position (``ALARM:3``).
"""

from __future__ import annotations

import re
import select
import socket
import time

import numpy as np

from tunekit.hardware.base import Robot, RobotMove
from tunekit.hardware.errors import (
    BenchConfigError,
    MotionStoppedError,
    RobotAlarmError,
    RobotConnectionError,
    RobotError,
    RobotRefusedError,
    RobotTimeoutError,
    grbl_alarm_text,
    grbl_error_text,
)
from tunekit.hardware.params import SerialRobotParams, defaults

_STATUS = re.compile(r"<([A-Za-z]+)(?::(\d+))?\|([^>]*)>")
_ALARM = re.compile(r"ALARM:(\d+)")
_ERROR = re.compile(r"error:(\d+)")
AXIS_LETTERS = "XYZABCUVW"


def parse_status(line: str) -> tuple[str, dict[str, list[float]]] | None:
    """``'<Idle|MPos:1.000,2.000,0.000|FS:0,0>'`` -> ``('Idle', {'MPos': [1.0, 2.0, 0.0], 'FS': [0, 0]})``."""
    match = _STATUS.search(line)
    if not match:
        return None
    state = match.group(1) + (f":{match.group(2)}" if match.group(2) else "")
    fields: dict[str, list[float]] = {}
    for part in match.group(3).split("|"):
        name, _, values = part.partition(":")
        try:
            fields[name] = [float(v) for v in values.split(",") if v]
        except ValueError:
            fields[name] = []
    return state, fields


_DEFAULTS = defaults(SerialRobotParams)


class SerialRobot(Robot):
    """A GRBL-style screw robot over pyserial: one axis per screw, relative rapid moves."""

    Params = SerialRobotParams
    check_params = SerialRobotParams.check_params  # builds the robot; on the model, so validation needs no import

    def __init__(
        self,
        url: str,
        axes: list[str] = _DEFAULTS["axes"],
        screw_names: list[str] | None = _DEFAULTS["screw_names"],
        units_per_screw: float = _DEFAULTS["units_per_screw"],
        origin: float | list[float] = _DEFAULTS["origin"],
        travel: tuple[float, float] | None = _DEFAULTS["travel"],
        feed_rate: float | None = _DEFAULTS["feed_rate"],
        baudrate: int = _DEFAULTS["baudrate"],
        timeout_s: float = _DEFAULTS["timeout_s"],
        motion_timeout_s: float = _DEFAULTS["motion_timeout_s"],
        poll_interval_s: float = _DEFAULTS["poll_interval_s"],
        startup_s: float = _DEFAULTS["startup_s"],
        home_timeout_s: float = _DEFAULTS["home_timeout_s"],
    ):
        axes = [a.upper() for a in axes]
        bad = [a for a in axes if len(a) != 1 or a not in AXIS_LETTERS]
        if bad or len(set(axes)) != len(axes) or not axes:
            raise BenchConfigError(f"serial-robot: axes {axes} must be distinct letters from {', '.join(AXIS_LETTERS)}, one per screw")
        self.url = url
        self.axes = axes
        self.num_screws = len(axes)
        if screw_names is not None and len(screw_names) != len(axes):
            raise BenchConfigError(f"serial-robot: {len(screw_names)} screw_names for {len(axes)} axes {axes}")
        self.screw_names = list(screw_names) if screw_names else list(axes)
        self.units_per_screw = float(units_per_screw)
        origin = np.broadcast_to(np.asarray(origin, dtype=np.float64), (len(axes),)) if np.ndim(origin) == 0 else np.asarray(origin, dtype=np.float64)
        if origin.shape != (len(axes),):
            raise BenchConfigError(f"serial-robot: origin needs one value or {len(axes)} (one per axis), got {origin.tolist()}")
        self.origin = origin.copy()
        self.travel = travel
        self.feed_rate = feed_rate
        self.baudrate = baudrate
        self.timeout_s, self.motion_timeout_s = timeout_s, motion_timeout_s
        self.poll_interval_s, self.startup_s, self.home_timeout_s = poll_interval_s, startup_s, home_timeout_s
        self.banner: str | None = None
        self.alarm_code: int | None = None
        self.messages: list[str] = []
        self._port = None
        self._buffer = bytearray()

    # -- connection -----------------------------------------------------------------------------
    def connect(self) -> None:
        if self._port is not None:
            return
        import serial

        try:
            self._port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.01, write_timeout=self.timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            self._port = None
            raise RobotConnectionError(f"robot {self.url}: cannot open ({exc}); is it connected and powered?") from None
        sock = getattr(self._port, "_socket", None)
        if isinstance(sock, socket.socket):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buffer.clear()
        state = self._wait_ready()
        if state.startswith("Alarm"):
            raise RobotAlarmError(
                f"robot {self.url} is in the Alarm state at connect; check the unit, then home it ($H) or unlock it "
                "($X) from its console, and connect again", None)

    def _wait_ready(self) -> str:
        """Wait until the controller answers a status query; its state.

        Opening a USB port resets an Arduino GRBL (DTR), which then boots for a second or two and
        prints its banner; pyserial's socket:// clears the input at open, so the banner may be gone.
        Either way the controller is ready once it answers ``?``.
        """
        end = time.monotonic() + max(self.startup_s, self.timeout_s)
        while True:
            line = self._readline(0.05)
            if line is not None and line.startswith("Grbl"):
                self.banner = line
            try:
                state, _ = self.status(timeout_s=0.25)
                return state
            except RobotTimeoutError:
                if time.monotonic() >= end:
                    raise RobotTimeoutError(f"robot {self.url}: no answer to a status query '?' within "
                                            f"{max(self.startup_s, self.timeout_s):g} s of opening; is it a GRBL controller?") from None

    def close(self) -> None:
        if self._port is not None:
            port, self._port = self._port, None
            sock = getattr(port, "_socket", None)
            try:
                if isinstance(sock, socket.socket):
                    # pyserial's socket:// close() sleeps 0.3 s "for quick reconnects"; a GRBL
                    # bridge needs no such pause, and a bench reconnects on every resume
                    try:
                        sock.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                    sock.close()
                    port._socket = None
                    port.is_open = False
                else:
                    port.close()
            except Exception:
                pass

    def describe(self) -> dict:
        return {"kind": "serial-robot", "url": self.url, "axes": self.axes, "units_per_screw": self.units_per_screw,
                "origin": self.origin.tolist(), "banner": self.banner}

    def resolution(self) -> np.ndarray:
        """GRBL takes and reports positions to 0.001 machine units (``move_command`` rounds to that)."""
        return np.full(self.num_screws, 0.001 / self.units_per_screw)

    def limits(self):
        if self.travel is None:
            return None
        low = (np.full(self.num_screws, self.travel[0]) - self.origin) / self.units_per_screw
        high = (np.full(self.num_screws, self.travel[1]) - self.origin) / self.units_per_screw
        return low, high

    # -- low-level I/O --------------------------------------------------------------------------
    def _require(self):
        if self._port is None:
            raise RobotConnectionError(f"robot {self.url}: not connected")
        return self._port

    def _write(self, data: bytes, what: str) -> None:
        port = self._require()
        try:
            port.write(data)
        except Exception as exc:
            self.close()
            raise RobotConnectionError(f"robot {self.url}: the connection failed sending {what} ({exc})") from None

    def _readline(self, timeout_s: float) -> str | None:
        """One reply line (without CR/LF), or None at the timeout."""
        self._require()
        end = time.monotonic() + timeout_s
        while True:
            newline = self._buffer.find(b"\n")
            if newline >= 0:
                line = bytes(self._buffer[:newline]).decode("ascii", "replace").strip()
                del self._buffer[: newline + 1]
                if line:
                    return line
                continue
            if time.monotonic() >= end:
                return None
            self._buffer.extend(self._read_some(min(0.01, max(0.0, end - time.monotonic()))))

    def _read_some(self, timeout_s: float) -> bytes:
        """What arrives within ``timeout_s`` (possibly nothing)."""
        port = self._require()
        sock = getattr(port, "_socket", None)
        try:
            if isinstance(sock, socket.socket):
                # pyserial's socket:// read() returns only at `size` bytes or its timeout; wait on
                # the socket instead and take whatever is there, so a reply costs no polling delay
                ready, _, _ = select.select([sock], [], [], timeout_s)
                if not ready:
                    return b""
                data = sock.recv(4096)
                if not data:
                    raise OSError("closed by the robot")
                return data
            return port.read(port.in_waiting or 1)
        except Exception as exc:
            self.close()
            raise RobotConnectionError(f"robot {self.url}: the connection dropped ({exc})") from None

    def _flush_input(self) -> None:
        stale = bytes(self._buffer) + self._read_some(0.0)
        self._buffer.clear()
        if stale:
            self._scan_unsolicited(stale.decode("ascii", "replace"))

    def _scan_unsolicited(self, text: str) -> None:
        # an alarm pushed between replies: remember it; the Alarm state (seen by the next status
        # poll) or error:9 (the next command) is what stops the caller, naming this code
        for alarm in _ALARM.finditer(text):
            self.alarm_code = int(alarm.group(1))

    def command(self, line: str, timeout_s: float | None = None) -> list[str]:
        """Send one line; the lines received up to its ``ok``.

        Raises:
            RobotRefusedError: ``error:n``. RobotAlarmError: ``ALARM:n``. RobotTimeoutError: no reply.
        """
        self._flush_input()
        self._write(line.encode("ascii") + b"\n", repr(line))
        received: list[str] = []
        end = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            reply = self._readline(max(0.0, end - time.monotonic()))
            if reply is None:
                raise RobotTimeoutError(f"robot {self.url}: no reply to {line!r} within {timeout_s or self.timeout_s:g} s")
            if reply == "ok":
                return received
            alarm = _ALARM.match(reply)
            if alarm:
                code = self.alarm_code = int(alarm.group(1))
                raise RobotAlarmError(f"robot {self.url}: {grbl_alarm_text(code)} after {line!r}; the robot has stopped "
                                      "and locks motion until it is cleared", code)
            error = _ERROR.match(reply)
            if error:
                code = int(error.group(1))
                locked = f" (the robot is locked by {grbl_alarm_text(self.alarm_code)})" if code == 9 and self.alarm_code else ""
                raise RobotRefusedError(f"robot {self.url} refused {line!r}: {grbl_error_text(code)}{locked}; nothing moved",
                                        code, line)
            if reply.startswith("[MSG:"):
                self.messages.append(reply)
            if reply.startswith("<"):
                continue
            received.append(reply)

    def status(self, timeout_s: float | None = None) -> tuple[str, np.ndarray | None]:
        """Real-time status: ``(state, positions)``; positions in normalised units (None if absent)."""
        self._flush_input()
        self._write(b"?", "a status query '?'")
        end = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            line = self._readline(max(0.0, end - time.monotonic()))
            if line is None:
                raise RobotTimeoutError(f"robot {self.url}: no status report to '?' within {timeout_s or self.timeout_s:g} s")
            if line.startswith("ALARM:"):
                self._scan_unsolicited(line)
                continue
            parsed = parse_status(line)
            if parsed is None:
                continue
            state, fields = parsed
            machine = fields.get("MPos")
            if machine is None and "WPos" in fields:
                machine = fields["WPos"]
            positions = None
            if machine is not None:
                if len(machine) < self.num_screws:
                    raise RobotError(f"robot {self.url} reports {len(machine)} axes, the bench needs {self.num_screws} ({', '.join(self.axes)})")
                order = [AXIS_LETTERS.index(a) for a in self.axes]
                machine_positions = np.asarray([machine[i] for i in order], dtype=np.float64)
                positions = (machine_positions - self.origin) / self.units_per_screw
            return state, positions

    # -- Robot ----------------------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        state, positions = self.status()
        if positions is None:
            raise RobotError(f"robot {self.url}: its status report has no MPos/WPos; set $10 so it reports positions")
        return positions

    def move_command(self, deltas: np.ndarray) -> str | None:
        """The G-code line for a relative move, or None when nothing moves."""
        machine = np.asarray(deltas, dtype=np.float64) * self.units_per_screw
        words = [f"{axis}{value:.3f}" for axis, value in zip(self.axes, machine) if abs(value) >= 0.0005]
        if not words:
            return None
        motion = "G0" if self.feed_rate is None else f"G1 F{self.feed_rate:g}"
        return f"G91 {motion} " + " ".join(words)

    def move(self, deltas: np.ndarray) -> RobotMove:
        deltas = self._check_deltas(deltas)
        start = time.perf_counter()
        line = self.start_move(deltas)
        if line is None:
            return RobotMove(deltas, self.positions(), 0.0)
        positions = self.wait_idle(self.motion_timeout_s, what=line)
        return RobotMove(deltas, positions, time.perf_counter() - start)

    def start_move(self, deltas: np.ndarray) -> str | None:
        """Send a relative move and return once GRBL has planned it (``ok``), not when it ends.

        ``move`` is this plus ``wait_idle``; ``robots`` starts every controller's move this way
        before waiting for any. Returns the line sent, or None when nothing moves.
        """
        line = self.move_command(self._check_deltas(deltas))
        if line is not None:
            self.command(line)
        return line

    def _check_deltas(self, deltas: np.ndarray) -> np.ndarray:
        deltas = np.asarray(deltas, dtype=np.float64).reshape(-1)
        if deltas.shape != (self.num_screws,):
            raise RobotError(f"robot {self.url}: a move needs {self.num_screws} deltas ({', '.join(self.screw_names)}), got {deltas.shape[0]}")
        return deltas

    def wait_idle(self, timeout_s: float, what: str = "the move") -> np.ndarray:
        """Poll ``?`` until Idle; the positions then. Stops the robot before raising a timeout."""
        end = time.monotonic() + timeout_s
        while True:
            state, positions = self.motion_state(what)
            if state == "Idle":
                return positions
            if time.monotonic() >= end:
                self.stop()
                raise RobotTimeoutError(f"robot {self.url}: {what!r} did not complete within {timeout_s:g} s "
                                        f"(state {state}); motion was stopped (feed hold, reset)")
            time.sleep(self.poll_interval_s)

    def motion_state(self, what: str = "the move") -> tuple[str, np.ndarray | None]:
        """One status poll while ``what`` runs: ``(state, positions)``.

        Raises:
            RobotAlarmError: the Alarm state (the code GRBL pushed with it, when it came).
            MotionStoppedError: a feed hold (someone pressed the hold button, or ``stop()``).
        """
        state, positions = self.status()
        if state.startswith("Alarm"):
            line = self._readline(0.02)  # GRBL pushes ALARM:n right after it stops
            if line:
                self._scan_unsolicited(line)
            raise RobotAlarmError(f"robot {self.url}: {grbl_alarm_text(self.alarm_code)} during {what!r}; the robot "
                                  "has stopped; check the unit and home it ($H) before going on", self.alarm_code)
        if state.startswith("Hold"):
            raise MotionStoppedError(f"robot {self.url}: motion is held (feed hold) during {what!r}; the robot is still")
        return state, positions

    def home(self) -> np.ndarray:
        self.command("$H", timeout_s=self.home_timeout_s)
        self.alarm_code = None
        return self.wait_idle(self.motion_timeout_s, what="$H")

    def unlock(self) -> None:
        """``$X``: clear an alarm lock (a person must have checked the unit first)."""
        self.command("$X")
        self.alarm_code = None

    def stop(self) -> None:
        """Feed hold, wait for the hold to complete, then soft reset to flush the plan. Never raises."""
        if self._port is None:
            return
        try:
            self._port.write(b"!")
            end = time.monotonic() + min(self.timeout_s, 2.0)
            while time.monotonic() < end:
                state, _ = self.status(timeout_s=0.5)
                if state in ("Hold:0", "Idle") or state.startswith("Alarm"):
                    break
                time.sleep(self.poll_interval_s)
            self._port.write(b"\x18")
            self._wait_banner_short()
        except Exception:
            pass

    def _wait_banner_short(self) -> None:
        end = time.monotonic() + min(self.timeout_s, 1.0)
        while time.monotonic() < end:
            line = self._readline(max(0.0, end - time.monotonic()))
            if line is None or line.startswith("Grbl"):
                return
