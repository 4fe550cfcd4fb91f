"""The loopback bench: a SCPI VNA server and fake GRBL robots around one simulated filter unit.

Three robot layouts (``robot_layout``), each served the way a real bench would be wired:

- ``single``: one GRBL server, one axis per screw (at most 6, ``XYZABC``): ``serial-robot``;
- ``controllers``: ceil(m / 6) GRBL servers of at most 6 axes each, on their own ports: ``robots``
  with one ``serial-robot`` table per server;
- ``gantry``: one GRBL gantry (X, Y, Z, A) whose screwdriver visits the screws laid out on a
  grid ``GANTRY_PITCH_MM`` apart: ``gantry-robot``;
- ``auto``: single up to 6 screws, controllers above.

Everything listens on 127.0.0.1 (ephemeral ports unless asked otherwise), runs in daemon threads
and stops by itself (``lifetime_s``) or on ``stop()``. The VNA's traces come from a
``CouplingMatrixFilter`` unit (any ``FilterModel`` will do) whose screws are the robot's axes:
``screw = machine_position / units_per_screw``. The clients talk to it exactly as to hardware
(PyVISA raw socket, pyserial ``socket://``), so every line of the bench path is exercised.

    with LoopbackBench(preset="easy-2", unit_seed=3) as loop:
        bench = loop.bench()            # a tunekit.hardware.bench.Bench on the loopback servers
        bench.connect()
        sweep = bench.measure()
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tunekit.filters.base import FilterModel
from tunekit.hardware.errors import BenchConfigError
from tunekit.hardware.loopback.grbl_server import GantryGrblServer, GrblServer, RobotFaults
from tunekit.hardware.loopback.handler_server import HandlerServer
from tunekit.hardware.loopback.unit import LoopbackUnit
from tunekit.hardware.loopback.vna_server import PERSONAS, ScpiVnaServer, VnaFaults

AXES = "XYZABC"
ROBOT_LAYOUTS = ("auto", "single", "controllers", "gantry")
#: the loopback gantry's screws sit on a square grid this far apart, the first at (GANTRY_PITCH_MM, GANTRY_PITCH_MM)
GANTRY_PITCH_MM = 25.0
#: its screwdriver engages a screw head at Z = GANTRY_ENGAGE_MM and travels at Z = GANTRY_CLEAR_MM (homed Z)
GANTRY_ENGAGE_MM = -10.0
GANTRY_CLEAR_MM = 0.0
#: the unit seeds ``mount(serial)`` draws from (held out from the seeds 0.. that training uses)
MOUNT_SEEDS = (100_000, 1_000_000)

__all__ = ["LoopbackBench", "LoopbackUnit", "ScpiVnaServer", "GrblServer", "GantryGrblServer", "VnaFaults",
           "RobotFaults", "PERSONAS", "ROBOT_LAYOUTS"]


class LoopbackBench:
    """Both loopback instruments around one unit.

    Args:
        filter_model: the simulated filter; default a ``coupling-matrix`` filter of ``preset``.
        preset: design used when no filter_model is given (coupling-matrix: default easy-2; another
            physics: its own default).
        unit_seed: which unit of the model is on the bench.
        start: ``(m,)`` screw positions at power-up (normalised); none draws them uniformly over the
            screw range with ``start_seed`` (the paper's random start).
        start_seed: seed of that draw.
        persona: which VNA ``*IDN?`` claims to be (rohde-schwarz, keysight-ena, keysight-pna).
        units_per_screw: robot machine units per normalised screw unit.
        travel_margin: the robot's own travel reaches this far past the screw range, screw units.
        rate: robot axis speed, machine units per second.
        sweep_time_s: simulated sweep time.
        host: loopback address.
        vna_port: VNA port (0: ephemeral).
        robot_port: robot port (0: ephemeral); with several controllers the first, the others the
            ports after it.
        lifetime_s: every server stops by itself after this long.
        robot_layout: ``auto``, ``single``, ``controllers`` or ``gantry`` (module docstring).
        handler_port: port of the unit handler (``mount`` over the handler protocol; 0: ephemeral).
        filter_options: parameters of the ``coupling-matrix`` filter of ``preset`` besides it
            (``{"coupling_screws": True}``), validated as a ``[filter]`` table is.
        physics: the filter model kind that simulates the unit when no filter_model is given:
            ``coupling-matrix`` (the default) or another registered one, e.g. ``combline``, the second
            physics (``docs/physics.md``), built from ``preset`` and ``filter_options`` the same way.

    Attributes:
        robots: every robot server, in screw order; ``robot`` is the first (the only one unless
            ``robot_layout`` is ``controllers``).
        groups: ``[(screw indices), ...]`` the screws of each robot server (the gantry's: all).
    """

    def __init__(self, filter_model: FilterModel | None = None, preset: str | None = None, unit_seed: int = 0,
                 start=None, start_seed: int = 0, persona: str = "rohde-schwarz", units_per_screw: float = 180.0,
                 travel_margin: float = 0.5, rate: float = 7200.0, sweep_time_s: float = 0.0,
                 host: str = "127.0.0.1", vna_port: int = 0, robot_port: int = 0, lifetime_s: float | None = 600.0,
                 robot_layout: str = "auto", filter_options: dict[str, Any] | None = None, handler_port: int = 0,
                 physics: str = "coupling-matrix"):
        if robot_layout not in ROBOT_LAYOUTS:
            raise BenchConfigError(f"loopback bench: robot_layout {robot_layout!r} is not one of {', '.join(ROBOT_LAYOUTS)}")
        if filter_model is None:
            filter_model = loopback_filter(physics, preset, filter_options or {})
        elif filter_options:
            raise BenchConfigError("loopback bench: filter_options go with preset; a filter_model given is used as it is")
        self.model = filter_model
        m = filter_model.num_screws
        if robot_layout == "auto":
            robot_layout = "single" if m <= len(AXES) else "controllers"
        if robot_layout == "single" and m > len(AXES):
            raise BenchConfigError(f"loopback bench: one loopback robot has at most {len(AXES)} axes ({AXES}); this filter "
                                   f"has {m} screws: use robot_layout 'controllers' (several robots) or 'gantry'")
        self.robot_layout = robot_layout
        self.units_per_screw = float(units_per_screw)
        low = filter_model.screw_low.detach().cpu().double().numpy()
        high = filter_model.screw_high.detach().cpu().double().numpy()
        if start is None:
            g = np.random.default_rng(start_seed)
            start = low + (high - low) * g.random(m)
        self.start_positions = np.asarray(start, dtype=np.float64).reshape(m)
        start_machine = self.start_positions * self.units_per_screw
        if robot_layout == "gantry":
            columns = math.ceil(math.sqrt(m))
            self.screw_xy_mm = np.array([[GANTRY_PITCH_MM * (1 + i % columns), GANTRY_PITCH_MM * (1 + i // columns)]
                                         for i in range(m)])
            self.groups = [list(range(m))]
            self.robots: list[GrblServer] = [GantryGrblServer(
                self.screw_xy_mm, engage_mm=GANTRY_ENGAGE_MM, screw_start_deg=start_machine, rate=rate, host=host,
                port=robot_port, lifetime_s=lifetime_s)]
        else:
            travel = (float(low.min() - travel_margin) * self.units_per_screw, float(high.max() + travel_margin) * self.units_per_screw)
            count = 1 if robot_layout == "single" else math.ceil(m / len(AXES))
            self.groups = [[int(i) for i in group] for group in np.array_split(np.arange(m), count)]
            self.robots = [GrblServer(axes=AXES[:len(group)], start=start_machine[group], travel=travel, rate=rate,
                                      host=host, port=robot_port + k if robot_port else 0, lifetime_s=lifetime_s)
                           for k, group in enumerate(self.groups)]
        self.robot = self.robots[0]
        self.axes = self.robot.axes
        self.unit = LoopbackUnit(filter_model, unit_seed, self.screws)
        self.vna = ScpiVnaServer(self.unit, persona=persona, host=host, port=vna_port, sweep_time_s=sweep_time_s,
                                 lifetime_s=lifetime_s)
        self.persona = persona
        self.host = self.vna.host
        self.serial: str | None = None
        self.handler = HandlerServer(self.mount, lambda: self.serial, host=host, port=handler_port, lifetime_s=lifetime_s)

    # -- the next unit ----------------------------------------------------------------------------
    @staticmethod
    def unit_seed_of(serial: str) -> int:
        """The unit seed of serial number ``serial``: the same serial is the same unit, whichever bench."""
        import hashlib

        low, high = MOUNT_SEEDS
        return low + int.from_bytes(hashlib.sha256(serial.encode()).digest()[:8], "big") % (high - low)

    def mount(self, serial: str) -> int:
        """Put unit ``serial`` on the bench in place of the one there: the filter's unit
        ``unit_seed_of(serial)`` with its screws at random positions drawn from that seed (a unit
        off the line), which the robot now stands at. Returns the unit seed.

        Raises:
            ValueError: the layout is a gantry (it counts screws from the bench file's start positions).
            RuntimeError: the robot is moving.
        """
        if self.robot_layout == "gantry":
            raise ValueError("the loopback gantry counts its screws from the bench file's start_positions, so another "
                             "unit needs another bench file; serve robot_layout single or controllers for production runs")
        seed = self.unit_seed_of(serial)
        low = self.model.screw_low.detach().cpu().double().numpy()
        high = self.model.screw_high.detach().cpu().double().numpy()
        start = low + (high - low) * np.random.default_rng(seed).random(self.model.num_screws)
        for server, group in zip(self.robots, self.groups):
            server.place(start[group] * self.units_per_screw)
        unit = LoopbackUnit(self.model, seed, self.screws)
        unit.fixture, unit.standard = self.unit.fixture, self.unit.standard
        self.unit = self.vna.unit = unit
        self.start_positions = start
        self.serial = serial
        return seed

    def screws(self) -> np.ndarray:
        """``(m,)`` the unit's true screw positions now, normalised: the robots' machine positions
        (the gantry's: the simulated screw angles) over ``units_per_screw``."""
        if self.robot_layout == "gantry":
            return self.robot.screw_angles() / self.units_per_screw
        return np.concatenate([r.machine_position() for r in self.robots]) / self.units_per_screw

    def tuned_screws(self) -> np.ndarray | None:
        return self.unit.tuned_screws()

    # -- life -----------------------------------------------------------------------------------
    def start(self) -> "LoopbackBench":
        started = []
        try:
            for server in [*self.robots, self.vna, self.handler]:
                server.start()
                started.append(server)
        except Exception:
            for server in started:
                server.stop()
            raise
        return self

    def stop(self) -> None:
        self.handler.stop()
        self.vna.stop()
        for server in self.robots:
            server.stop()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def stopping(self) -> bool:
        return self.vna.stopping or any(r.stopping for r in self.robots)

    # -- clients --------------------------------------------------------------------------------
    def bench_table(self, vna: dict[str, Any] | None = None, robot: dict[str, Any] | None = None, **bench) -> dict[str, Any]:
        """The ``[hardware]`` table that connects to these servers (overrides merged in).

        ``robot`` overrides merge into the robot table, or with several controllers into each
        controller's table (``{"timeout_s": 0.5}`` fits every layout). The gantry's table holds the
        screws' positions now as ``start_positions``: the gantry counts from there.
        """
        spec = self.model.spec
        table: dict[str, Any] = {
            "kind": "bench",
            "screw_low": [float(v) for v in self.model.screw_low.tolist()],
            "screw_high": [float(v) for v in self.model.screw_high.tolist()],
            "max_move": 0.25,
            "passband_mhz": [float(spec.passband_mhz[0]), float(spec.passband_mhz[1])],
            "return_loss_db": float(spec.return_loss_db),
            "vna": {"kind": "scpi-vna", "resource": f"TCPIP::{self.host}::{self.vna.port}::SOCKET",
                    "dialect": self.persona, "timeout_s": 2.0, "sweep_timeout_s": 10.0},
            "robot": self._robot_table(robot or {}),
        }
        table["vna"].update(vna or {})
        table.update(bench)
        return table

    def _robot_table(self, overrides: dict[str, Any]) -> dict[str, Any]:
        names = list(self.model.screw_names)
        timeouts = {"timeout_s": 2.0, "motion_timeout_s": 10.0}
        if self.robot_layout == "gantry":
            return {"kind": "gantry-robot", "url": self.robot_url(0), "screw_xy_mm": self.screw_xy_mm.tolist(),
                    "screw_names": names, "rotary_axis": "A", "lift_axis": "Z", "units_per_screw": self.units_per_screw,
                    "engage_mm": GANTRY_ENGAGE_MM, "clear_mm": GANTRY_CLEAR_MM,
                    "start_positions": [float(v) for v in self.screws()], **timeouts, **overrides}
        controllers = [{"kind": "serial-robot", "url": self.robot_url(k), "axes": list(server.axes),
                        "screw_names": [names[i] for i in group], "units_per_screw": self.units_per_screw, **timeouts}
                       for k, (server, group) in enumerate(zip(self.robots, self.groups))]
        if self.robot_layout == "single":
            return {**controllers[0], **overrides}
        return {"kind": "robots", "controllers": [{**c, **overrides} for c in controllers]}

    def robot_url(self, k: int = 0) -> str:
        """The pyserial URL of robot server ``k``."""
        return f"socket://{self.host}:{self.robots[k].port}"

    def handler_url(self) -> str:
        """The URL of the unit handler (``tunekit apply ... --units N --handler URL``)."""
        return f"socket://{self.host}:{self.handler.port}"

    def bench_toml(self, **overrides) -> str:
        import tomli_w

        return tomli_w.dumps({"hardware": self.bench_table(**overrides)})

    def bench(self, **overrides):
        """A ``Bench`` built from ``bench_table`` (through the registry, as a recipe would)."""
        from tunekit.plugins import registry

        table = self.bench_table(**overrides)
        table.pop("kind")
        return registry("hardware").get("bench").build(table)

    def describe(self) -> dict[str, Any]:
        return {"vna_port": self.vna.port, "robot_port": self.robot.port, "handler_port": self.handler.port, "robot_ports": [r.port for r in self.robots],
                "robot_layout": self.robot_layout, "host": self.host, "persona": self.persona,
                "screw_names": list(self.model.screw_names), "start": self.start_positions.tolist(),
                "tuned": None if self.tuned_screws() is None else self.tuned_screws().tolist()}


def loopback_filter(physics: str, preset: str | None, options: dict[str, Any]) -> FilterModel:
    """The ``physics`` filter (a registered filter kind) of ``preset`` with ``options``, float64 where the
    model has a dtype, validated as a ``[filter]`` table is (an unknown kind or preset names the valid ones)."""
    from tunekit.plugins import registry
    from tunekit.registry import validate_params

    component = registry("filter").get(physics)
    if preset is None and physics == "coupling-matrix":
        preset = "easy-2"
    table: dict[str, Any] = {} if preset is None else {"preset": preset}
    if "dtype" in component.params.model_fields:
        table["dtype"] = "float64"
    params = validate_params(component.params, {**table, **options}, "filter")
    return component.build(params)
