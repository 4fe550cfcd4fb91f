"""``robots``: several robot controllers as one robot, their screws one after another.

A factory bench for a filter with more screws than one controller has axes (a GRBL board drives
at most 6, ``XYZABC``; the letters stop at 9) puts several controllers side by side::

    [hardware.robot]
    kind = "robots"
    [[hardware.robot.controllers]]
    kind = "serial-robot"
    url = "/dev/ttyUSB0"
    axes = ["X", "Y", "Z", "A", "B", "C"]
    screw_names = ["R1", "R2", "R3", "R4", "R5", "R6"]
    [[hardware.robot.controllers]]
    kind = "serial-robot"
    url = "/dev/ttyUSB1"
    axes = ["X", "Y", "Z", "A", "B"]
    screw_names = ["M12", "M23", "M34", "M45", "M56"]

The bench's screws are the controllers' screws in this order. A move sends each controller its
slice and the controllers move at the same time: every controller that can start a move and
return (``serial-robot``'s ``start_move``) is started first, one that cannot (``gantry-robot``)
then makes its move while they run, and the started ones are polled in turn until each is Idle.
A fault in any (an alarm, a refusal, a timeout, a dropped link, Ctrl-C) stops every controller
(feed hold, reset) and is raised naming the controller (``controllers.1 (serial-robot
socket://...)``), its type kept (``RobotAlarmError`` and its code, ...).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from tunekit.errors import TunekitError
from tunekit.hardware.base import Robot, RobotMove
from tunekit.hardware.errors import BenchConfigError, RobotError, RobotTimeoutError
from tunekit.hardware.params import MultiRobotParams, component_role


def build_controllers(tables: list[Any]) -> tuple[list[Robot], list[str]]:
    """The robots of ``controllers`` tables, and every problem found (``controllers.<i>.<key>: message``).

    Each table must name a registered robot component other than ``robots`` and be valid for it;
    screw names and ports (``url``) must be unique across the controllers. A ``Robot`` instance is taken as it is.
    """
    import tunekit.plugins as plugins
    from tunekit.recipe import validate_component

    hardware = plugins.registry("hardware")

    def robots_installed() -> str:  # for messages only: it imports the robots' classes
        return ", ".join(c.name for c in hardware if component_role(c) == "robot" and c.cls is not MultiRobot)

    robots: list[Robot] = []
    problems: list[str] = []
    owner: dict[str, int] = {}  # screw name -> controller
    urls: dict[str, int] = {}
    for i, table in enumerate(tables):
        where = f"controllers.{i}"
        if isinstance(table, Robot):
            robot = table
        elif not isinstance(table, dict):
            problems.append(f"{where}: must be a table (a [[hardware.robot.controllers]] with a kind), got {table!r}")
            continue
        else:
            kind = table.get("kind")
            component = hardware.get(kind) if isinstance(kind, str) and kind in hardware else None
            if component is not None and component_role(component) != "robot":
                problems.append(f"{where}.kind: {kind!r} is not a robot; robots installed: {robots_installed()}")
                continue
            if component is not None and issubclass(component.cls, MultiRobot):
                problems.append(f"{where}.kind: a controller cannot itself be {kind!r}; list every controller in this "
                                f"table ({robots_installed()})")
                continue
            found: list[str] = []
            spec = validate_component("hardware", where, dict(table), plugins, lambda path, msg: found.append(f"{path}: {msg}"))
            problems += found
            if found or spec is None:
                continue
            try:
                robot = spec.component.build(spec.params)
            except TunekitError as exc:
                problems.append(f"{where}: {exc}")
                continue
        url = getattr(robot, "url", None)
        if url is not None and url in urls:
            problems.append(f"{where}.url: {url!r} is controllers.{urls[url]}'s too; each controller has its own port")
        urls.setdefault(url, i)
        for name in robot.screw_names:
            if name in owner:
                problems.append(f"{where}.screw_names: {name!r} is already a screw of controllers.{owner[name]}; screw names "
                                "must be unique across the controllers (give each controller its screw_names)")
            owner.setdefault(name, i)
        robots.append(robot)
    return robots, problems


class MultiRobot(Robot):
    """Several robot controllers as one robot: their screws in order, moving at the same time."""

    Params = MultiRobotParams
    check_params = MultiRobotParams.check_params  # each controller's table; on the model, so validation needs no import

    def __init__(self, controllers: list[dict[str, Any] | Robot]):
        robots, problems = build_controllers(controllers)
        if problems:
            raise BenchConfigError("robots: " + "; ".join(problems))
        self.controllers = robots
        sizes = [r.num_screws for r in robots]
        ends = np.cumsum(sizes)
        self.slices = [slice(int(end - size), int(end)) for size, end in zip(sizes, ends)]
        self.num_screws = int(ends[-1])
        self.screw_names = [name for r in robots for name in r.screw_names]
        self.dead_reckoned = any(r.dead_reckoned for r in robots)

    def label(self, i: int) -> str:
        """How errors name controller ``i``: ``controllers.1 (serial-robot socket://127.0.0.1:5027)``."""
        described = self.controllers[i].describe()
        where = described.get("url") or described.get("resource") or ""
        return f"controllers.{i} ({' '.join(str(v) for v in (described.get('kind', type(self.controllers[i]).__name__), where) if v)})"

    # -- connection -----------------------------------------------------------------------------
    def connect(self) -> None:
        self._each("connect", lambda r: r.connect())

    def close(self) -> None:
        for robot in self.controllers:
            try:
                robot.close()
            except Exception:
                pass

    def describe(self) -> dict:
        return {"kind": "robots", "controllers": [{**r.describe(), "screw_names": list(r.screw_names)} for r in self.controllers]}

    # -- Robot ----------------------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        return np.concatenate(self._each("positions", lambda r: np.asarray(r.positions(), dtype=np.float64)))

    def limits(self):
        travels = [r.limits() for r in self.controllers]
        if all(t is None for t in travels):
            return None
        low = [np.full(r.num_screws, -np.inf) if t is None else np.asarray(t[0], dtype=np.float64) for r, t in zip(self.controllers, travels)]
        high = [np.full(r.num_screws, np.inf) if t is None else np.asarray(t[1], dtype=np.float64) for r, t in zip(self.controllers, travels)]
        return np.concatenate(low), np.concatenate(high)

    def resolution(self) -> np.ndarray:
        return np.concatenate([np.asarray(r.resolution(), dtype=np.float64) for r in self.controllers])

    def restore_positions(self, positions: np.ndarray) -> None:
        """Restore the dead-reckoned controllers' slices; the others read their positions back."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1)
        if positions.shape != (self.num_screws,):
            raise BenchConfigError(f"robots: restore_positions needs {self.num_screws} positions, got {positions.shape[0]}")
        for robot, part in zip(self.controllers, self.slices):
            if robot.dead_reckoned:
                robot.restore_positions(positions[part])

    def move_command(self, deltas: np.ndarray) -> str | None:
        """Each controller's G-code for its slice (``controllers.<i>: ...`` joined by `` | ``), or None."""
        deltas = np.asarray(deltas, dtype=np.float64).reshape(-1)
        commands = []
        for i, (robot, part) in enumerate(zip(self.controllers, self.slices)):
            command = robot.move_command(deltas[part]) if hasattr(robot, "move_command") else None
            if command:
                commands.append(f"controllers.{i}: {command}")
        return " | ".join(commands) or None

    def move(self, deltas: np.ndarray) -> RobotMove:
        deltas = np.asarray(deltas, dtype=np.float64).reshape(-1)
        if deltas.shape != (self.num_screws,):
            raise RobotError(f"robots: a move needs {self.num_screws} deltas ({', '.join(self.screw_names)}), got {deltas.shape[0]}")
        start = time.perf_counter()
        positions: list[np.ndarray | None] = [None] * len(self.controllers)
        running: dict[int, tuple[str, float]] = {}  # controller -> (its line, deadline)
        deferred: list[int] = []
        current: int | None = None
        try:
            for current, (robot, part) in enumerate(zip(self.controllers, self.slices)):
                if not (hasattr(robot, "start_move") and hasattr(robot, "motion_state")):
                    deferred.append(current)
                    continue
                line = robot.start_move(deltas[part])
                if line is not None:
                    running[current] = (line, time.monotonic() + robot.motion_timeout_s)
            for current in deferred:
                positions[current] = self.controllers[current].move(deltas[self.slices[current]]).positions
            if deferred:  # their moves took a while: the started ones get their full time from here
                running = {i: (line, time.monotonic() + self.controllers[i].motion_timeout_s) for i, (line, _) in running.items()}
            while running:
                for current in list(running):
                    robot, (line, deadline) = self.controllers[current], running[current]
                    state, here = robot.motion_state(line)
                    if state == "Idle":
                        positions[current] = here
                        del running[current]
                    elif time.monotonic() >= deadline:
                        raise RobotTimeoutError(f"robot {getattr(robot, 'url', '')}: {line!r} did not complete within "
                                                f"{robot.motion_timeout_s:g} s (state {state})")
                if running:
                    time.sleep(min(getattr(self.controllers[i], "poll_interval_s", 0.002) for i in running))
            for current, robot in enumerate(self.controllers):
                if positions[current] is None:
                    positions[current] = np.asarray(robot.positions(), dtype=np.float64)
        except BaseException as exc:
            self.stop()
            self._name(exc, current, "every controller was stopped (feed hold, reset)")
            raise
        return RobotMove(deltas, np.concatenate(positions), time.perf_counter() - start)

    def home(self) -> np.ndarray:
        """Home each controller in turn; a fault stops them all."""
        try:
            return np.concatenate(self._each("home", lambda r: np.asarray(r.home(), dtype=np.float64)))
        except BaseException:
            self.stop()
            raise

    def unlock(self) -> None:
        """``$X`` on every controller that has it (a person must have checked the unit first)."""
        self._each("unlock", lambda r: r.unlock() if hasattr(r, "unlock") else None)

    def stop(self) -> None:
        """Stop every controller (feed hold, reset). Never raises."""
        for robot in self.controllers:
            try:
                robot.stop()
            except Exception:
                pass

    # -- helpers --------------------------------------------------------------------------------
    def _each(self, what: str, call) -> list:
        out = []
        for i, robot in enumerate(self.controllers):
            try:
                out.append(call(robot))
            except TunekitError as exc:
                self._name(exc, i)
                raise
        return out

    def _name(self, exc: BaseException, i: int | None, note: str = "") -> None:
        """Put the controller's name in front of ``exc``'s message (its type and fields stay)."""
        if i is None or not isinstance(exc, TunekitError) or getattr(exc, "controller", None) is not None:
            return
        message = str(exc.args[0]) if exc.args else type(exc).__name__
        exc.args = (f"robots: {self.label(i)}: {message}" + (f"; {note}" if note else ""),)
        exc.controller = i
