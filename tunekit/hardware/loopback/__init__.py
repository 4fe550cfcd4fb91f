"""The loopback bench: a SCPI VNA server and a fake GRBL robot around one simulated filter unit.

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

from typing import Any

import numpy as np

from tunekit.filters.base import FilterModel
from tunekit.hardware.loopback.grbl_server import GrblServer, RobotFaults
from tunekit.hardware.loopback.unit import LoopbackUnit
from tunekit.hardware.loopback.vna_server import PERSONAS, ScpiVnaServer, VnaFaults

AXES = "XYZABC"

__all__ = ["LoopbackBench", "LoopbackUnit", "ScpiVnaServer", "GrblServer", "VnaFaults", "RobotFaults", "PERSONAS"]


class LoopbackBench:
    """Both loopback instruments around one unit.

    Args:
        filter_model: the simulated filter; default a ``coupling-matrix`` filter of ``preset``.
        preset: coupling-matrix preset used when no filter_model is given.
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
        robot_port: robot port (0: ephemeral).
        lifetime_s: both servers stop by themselves after this long.
    """

    def __init__(self, filter_model: FilterModel | None = None, preset: str = "easy-2", unit_seed: int = 0,
                 start=None, start_seed: int = 0, persona: str = "rohde-schwarz", units_per_screw: float = 180.0,
                 travel_margin: float = 0.5, rate: float = 7200.0, sweep_time_s: float = 0.0,
                 host: str = "127.0.0.1", vna_port: int = 0, robot_port: int = 0, lifetime_s: float | None = 600.0):
        if filter_model is None:
            from tunekit.filters.coupling_matrix import CouplingMatrixFilter

            filter_model = CouplingMatrixFilter(preset=preset, dtype="float64")
        self.model = filter_model
        m = filter_model.num_screws
        if m > len(AXES):
            raise ValueError(f"the loopback robot has at most {len(AXES)} axes ({AXES}); this filter has {m} screws")
        self.axes = AXES[:m]
        self.units_per_screw = float(units_per_screw)
        low = filter_model.screw_low.detach().cpu().double().numpy()
        high = filter_model.screw_high.detach().cpu().double().numpy()
        if start is None:
            g = np.random.default_rng(start_seed)
            start = low + (high - low) * g.random(m)
        self.start_positions = np.asarray(start, dtype=np.float64).reshape(m)
        travel = (float(low.min() - travel_margin) * self.units_per_screw, float(high.max() + travel_margin) * self.units_per_screw)
        self.robot = GrblServer(axes=self.axes, start=self.start_positions * self.units_per_screw, travel=travel,
                                rate=rate, host=host, port=robot_port, lifetime_s=lifetime_s)
        self.unit = LoopbackUnit(filter_model, unit_seed, self.screws)
        self.vna = ScpiVnaServer(self.unit, persona=persona, host=host, port=vna_port, sweep_time_s=sweep_time_s,
                                 lifetime_s=lifetime_s)
        self.persona = persona
        self.host = self.vna.host

    def screws(self) -> np.ndarray:
        """``(m,)`` the unit's screw positions now (the robot's machine position, normalised)."""
        return self.robot.machine_position() / self.units_per_screw

    def tuned_screws(self) -> np.ndarray | None:
        return self.unit.tuned_screws()

    # -- life -----------------------------------------------------------------------------------
    def start(self) -> "LoopbackBench":
        self.robot.start()
        try:
            self.vna.start()
        except Exception:
            self.robot.stop()
            raise
        return self

    def stop(self) -> None:
        self.vna.stop()
        self.robot.stop()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def stopping(self) -> bool:
        return self.vna.stopping or self.robot.stopping

    # -- clients --------------------------------------------------------------------------------
    def bench_table(self, vna: dict[str, Any] | None = None, robot: dict[str, Any] | None = None, **bench) -> dict[str, Any]:
        """The ``[hardware]`` table that connects to these servers (overrides merged in)."""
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
            "robot": {"kind": "serial-robot", "url": f"socket://{self.host}:{self.robot.port}", "axes": list(self.axes),
                      "screw_names": list(self.model.screw_names), "units_per_screw": self.units_per_screw,
                      "timeout_s": 2.0, "motion_timeout_s": 10.0},
        }
        table["vna"].update(vna or {})
        table["robot"].update(robot or {})
        table.update(bench)
        return table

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
        return {"vna_port": self.vna.port, "robot_port": self.robot.port, "host": self.host, "persona": self.persona,
                "screw_names": list(self.model.screw_names), "start": self.start_positions.tolist(),
                "tuned": None if self.tuned_screws() is None else self.tuned_screws().tolist()}
