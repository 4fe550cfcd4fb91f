"""The hardware components' recipe parameters, importable without torch (or numpy).

One ``ComponentParams`` model per hardware component (``[hardware]``, ``[hardware.vna]``,
``[hardware.robot]`` tables); the classes take these fields as their constructor's parameters
(``Params``; their defaults are read from here, see ``defaults``) and ``tunekit.hardware``
registers each class lazily with its model, so ``tunekit list hardware``, ``tunekit schema`` and
``tunekit validate --no-build`` read them without importing the implementation. A default lives
here and nowhere else.

A model's ``role`` says what the component is (``vna``, ``robot``, or None for a whole bench)
without importing its class; the checks of how a robot's parameters fit together (building it:
a robot's constructor connects nothing) are the model's ``check_params``.
"""

from __future__ import annotations

import importlib
from typing import Annotated, Any, ClassVar, Literal

import pydantic
from pydantic import AfterValidator, BaseModel, Field

from tunekit.errors import TunekitError
from tunekit.registry import ComponentParams


def defaults(model: type[BaseModel]) -> dict[str, Any]:
    """``{field: default}`` of ``model``'s optional fields: the defaults of a constructor that keeps its
    parameters named (``def __init__(self, url: str, baudrate: int = _DEFAULTS["baudrate"])``)."""
    return {name: field.get_default(call_default_factory=True)
            for name, field in model.model_fields.items() if not field.is_required()}


def component_role(component) -> str | None:
    """``vna``, ``robot`` or None of a registered hardware component: its params model's ``role`` when
    the model declares one (no import), else its class's."""
    model = component.params
    if "role" in getattr(model, "__class_vars__", ()):
        return model.role
    return getattr(component.cls, "role", None)


def _check_table(role: str):
    """A ``[hardware.<role>]`` table: its kind must be a registered component of that role."""

    def check(table: dict[str, Any]) -> dict[str, Any]:
        from tunekit.plugins import registry
        from tunekit.recipe import validate_component

        problems: list[str] = []
        hardware = registry("hardware")
        kind = table.get("kind")
        if isinstance(kind, str) and kind in hardware and component_role(hardware.get(kind)) != role:
            fitting = [c.name for c in hardware if component_role(c) == role]
            raise ValueError(f"kind {kind!r} is not a {role}; {role}s installed: {', '.join(fitting) or 'none'}")
        spec = validate_component("hardware", role, dict(table), _Plugins(), lambda path, msg: problems.append(f"{path}: {msg}"))
        if problems:
            raise ValueError("; ".join(problems))
        return {"kind": spec.component.name, **spec.params.model_dump()}

    return check


class _Plugins:
    def registry(self, kind: str):
        from tunekit.plugins import registry

        return registry(kind)


VnaTable = Annotated[dict[str, Any], AfterValidator(_check_table("vna"))]
RobotTable = Annotated[dict[str, Any], AfterValidator(_check_table("robot"))]


class Fixture(pydantic.BaseModel):
    """The fixture between the VNA's reference plane and the filter's port 1, as measured
    (``tunekit bench fixture``) or read off the VNA's port extension."""

    model_config = pydantic.ConfigDict(extra="forbid")

    port_phase_deg: float = Field(0.0, ge=-180, le=180, allow_inf_nan=False, description="port phase loading theta, degrees")
    cable_delay_ns: float = Field(0.0, ge=-100, le=100, allow_inf_nan=False, description=(
        "one-way delay tau from the reference plane to the port, ns"))
    source: str = Field("bench file", max_length=200, description="where the numbers come from")


class BenchParams(ComponentParams):
    """Parameters of ``bench`` (``tunekit.hardware.bench.Bench``)."""

    role: ClassVar[str | None] = None

    vna: Annotated[VnaTable, Field(description="the hardware.vna table: kind = \"scpi-vna\" and its parameters")]
    robot: Annotated[RobotTable, Field(description=(
        "the hardware.robot table: kind = \"serial-robot\" and its parameters"))]
    screw_low: Annotated[float | list[float], Field(description=(
        "soft lower limit, one value or one per screw, normalised screw units"))] = -3.0
    screw_high: Annotated[float | list[float], Field(description=(
        "soft upper limit, one value or one per screw, normalised screw units"))] = 3.0
    max_move: Annotated[Annotated[float, Field(gt=0)] | list[float], Field(description=(
        "largest move of one screw in one step, normalised units (the paper's step is 0.25)"))] = 0.25
    on_limit: Annotated[Literal["clip", "stop"], Field(description=(
        "a move past a soft limit: clip (cut it at the limit, record the screws cut) or stop (refuse the whole "
        "move with SoftLimitError)"))] = "clip"
    wide_steps: Annotated[Literal["split", "refuse"], Field(description=(
        "a policy step wider than max_move: split (several moves of at most max_move, then one sweep) or "
        "refuse (tunekit apply stops before the first move, naming the step and max_move)"))] = "split"
    passband_mhz: Annotated[tuple[float, float] | None, Field(description=(
        "spec passband (f1, f2), MHz (none: the trained filter's)"))] = None
    return_loss_db: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "spec return loss, dB (none: the trained filter's)"))] = None
    insertion_loss_db: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "spec insertion loss, dB (none: none, or the trained filter's)"))] = None
    dry_run: Annotated[bool, Field(description="record and print the moves, send none to the robot")] = False
    journal: Annotated[str | None, Field(description=(
        "journal folder (none: no journal; ``tunekit apply`` puts one in its output folder)"))] = None
    fsync: Annotated[bool, Field(description=(
        "fsync every journal record (survives a power cut; costs a disk sync per record)"))] = True
    touchstone: Annotated[bool, Field(description=(
        "write a Touchstone snapshot of every measurement into the journal"))] = True
    fixture: Annotated[Fixture | None, Field(description=(
        "the fixture at port 1 (port_phase_deg, cable_delay_ns, source), from tunekit bench fixture or the VNA's "
        "port extension; apply compares it with the fixture a phase-reading policy trained behind (none: unknown)"))] = None


class ScpiVnaParams(ComponentParams):
    """Parameters of ``scpi-vna`` (``tunekit.hardware.scpi_vna.ScpiVna``)."""

    role: ClassVar[str | None] = "vna"

    resource: Annotated[str, Field(description=(
        "VISA resource string: a raw socket ``TCPIP::192.168.0.10::5025::SOCKET`` (R&S and Keysight both listen "
        "on 5025), or ``TCPIP::host::INSTR`` (VXI-11), ``USB::...``"))]
    dialect: Annotated[Literal["rohde-schwarz", "keysight-ena", "keysight-pna"], Field(description=(
        "command set: rohde-schwarz (ZNB/ZND/ZNA/ZVA), keysight-ena (E5071C) or keysight-pna (PNA, PNA-X, E5080)"))] = "rohde-schwarz"
    start_mhz: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "sweep start, MHz (none: keep the instrument's, or take the filter model's)"))] = None
    stop_mhz: Annotated[Annotated[float, Field(gt=0)] | None, Field(description="sweep stop, MHz")] = None
    points: Annotated[Annotated[int, Field(ge=2, le=100_001)] | None, Field(description="sweep points")] = None
    if_bandwidth_hz: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "IF bandwidth, Hz (none: leave as set on the instrument)"))] = None
    channel: Annotated[int, Field(ge=1, description="measurement channel number")] = 1
    bits: Annotated[Literal[32, 64], Field(description="binary transfer precision: REAL,32 or REAL,64")] = 32
    measure_s21: Annotated[bool, Field(description=(
        "also read S21 (needed for insertion-loss or rejection specs and for records)"))] = True
    timeout_s: Annotated[float, Field(gt=0, description=(
        "reply timeout for every read except the sweep, seconds"))] = 2.0
    sweep_timeout_s: Annotated[float, Field(gt=0, description=(
        "how long one sweep may take before *OPC? counts as lost, seconds"))] = 30.0
    open_timeout_s: Annotated[float, Field(gt=0, description="connection timeout, seconds")] = 3.0
    retries: Annotated[int, Field(ge=0, le=10, description=(
        "reconnect-and-repeat attempts after a timeout, a dropped connection or a bad block"))] = 2
    retry_delay_s: Annotated[float, Field(ge=0, description=(
        "pause before each retry, seconds (doubles each time)"))] = 0.05
    visa_library: Annotated[str, Field(description=(
        "PyVISA backend: \"@py\" (pyvisa-py, pure Python) or \"\" for the system VISA (NI, Keysight)"))] = "@py"
    require_correction: Annotated[bool, Field(description=(
        "refuse to measure while the instrument's error correction (calibration) is off"))] = False
    grid_tolerance_hz: Annotated[float, Field(gt=0, le=1e6, description=(
        "largest difference between a read-back stimulus point and the commanded grid, Hz (instruments "
        "set frequencies to about 1 Hz)"))] = 1.0


class RobotParams(ComponentParams):
    """Base of a robot's parameters: ``check_params`` builds the robot ``robot_class`` names (``module:Class``)."""

    role: ClassVar[str | None] = "robot"
    robot_class: ClassVar[str]

    @classmethod
    def check_params(cls, params) -> list[str]:
        """Problems between parameters, found at recipe validation by building the robot (a robot's
        constructor connects nothing)."""
        module, _, name = cls.robot_class.partition(":")
        robot = getattr(importlib.import_module(module), name)
        try:
            robot(**{field: getattr(params, field) for field in type(params).model_fields})
        except TunekitError as exc:
            return [str(exc)]
        return []


Url = Annotated[str, Field(description=(
    "pyserial URL: ``/dev/ttyUSB0``, ``COM3``, ``socket://127.0.0.1:PORT``, ``rfc2217://host:port``"))]
Baudrate = Annotated[int, Field(gt=0, description="serial speed (ignored by socket:// URLs)")]
TimeoutS = Annotated[float, Field(gt=0, description="how long to wait for a reply to one line, seconds")]
StartupS = Annotated[float, Field(ge=0, description=(
    "how long to wait for the banner after opening (GRBL resets when the port opens)"))]
HomeTimeoutS = Annotated[float, Field(gt=0, description="how long the homing cycle may take, seconds")]


class SerialRobotParams(RobotParams):
    """Parameters of ``serial-robot`` (``tunekit.hardware.serial_robot.SerialRobot``)."""

    robot_class: ClassVar[str] = "tunekit.hardware.serial_robot:SerialRobot"

    url: Url
    axes: Annotated[list[str], Field(description=(
        "one axis letter per screw, in screw order (X, Y, Z, A, B, C ...)"))] = ["X", "Y", "Z", "A"]
    screw_names: Annotated[list[str] | None, Field(description=(
        "a name per screw (default the axis letters)"))] = None
    units_per_screw: Annotated[float, Field(gt=0, description=(
        "machine units (degrees of screw rotation, mm of lead) per normalised screw unit; 180 maps the "
        "simulator's +-3 to +-540 degrees, as in the paper"))] = 180.0
    origin: Annotated[float | list[float], Field(description=(
        "machine position of screw position 0, per axis or one value for all, machine units"))] = 0.0
    travel: Annotated[tuple[float, float] | None, Field(description=(
        "(low, high) machine travel the controller enforces, machine units (for reports; the bench's soft limits "
        "are the ones that guard)"))] = None
    feed_rate: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "none moves with G0 (rapid); a number moves with G1 at this feed, machine units/min"))] = None
    baudrate: Baudrate = 115200
    timeout_s: TimeoutS = 2.0
    motion_timeout_s: Annotated[float, Field(gt=0, description=(
        "how long one move may take until Idle, seconds"))] = 30.0
    poll_interval_s: Annotated[float, Field(gt=0, description=(
        "status polling period while a move runs, seconds"))] = 0.002
    startup_s: StartupS = 2.0
    home_timeout_s: HomeTimeoutS = 120.0


class MultiRobotParams(RobotParams):
    """Parameters of ``robots`` (``tunekit.hardware.multi_robot.MultiRobot``)."""

    controllers: Annotated[list[dict[str, Any]], Field(min_length=1, description=(
        "one table per controller (``[[hardware.robot.controllers]]``), each a robot component: kind = "
        "\"serial-robot\" and its parameters; the bench's screws are theirs, in this order"))]

    @classmethod
    def check_params(cls, params) -> list[str]:
        """Each controller's table, checked at recipe validation as ``[hardware.robot]`` is."""
        from tunekit.hardware.multi_robot import build_controllers

        return [f"hardware.{problem}" for problem in build_controllers(params.controllers)[1]]


class GantryRobotParams(RobotParams):
    """Parameters of ``gantry-robot`` (``tunekit.hardware.gantry_robot.GantryRobot``)."""

    robot_class: ClassVar[str] = "tunekit.hardware.gantry_robot:GantryRobot"

    url: Url
    screw_xy_mm: Annotated[list[tuple[float, float]], Field(min_length=1, description=(
        "[x, y] machine position of each screw head, mm, in screw order"))]
    screw_names: Annotated[list[str] | None, Field(description="a name per screw (default S1, S2, ...)")] = None
    rotary_axis: Annotated[str, Field(description="the axis that turns the screwdriver, degrees")] = "A"
    lift_axis: Annotated[str, Field(description="the axis that raises (+) and lowers (-) the screwdriver, mm")] = "Z"
    units_per_screw: Annotated[float, Field(gt=0, description=(
        "degrees of the rotary axis per normalised screw unit; 180 maps the simulator's +-3 to +-540 degrees"))] = 180.0
    engage_mm: Annotated[float, Field(description=(
        "lift-axis position at which the screwdriver sits in a screw head, mm"))] = -10.0
    clear_mm: Annotated[float, Field(description=(
        "lift-axis position at which the head travels clear of every screw, mm (above engage_mm)"))] = 0.0
    start_positions: Annotated[list[float] | None, Field(description=(
        "the screws' positions when the bench connects, normalised units (none: all zero); a resumed apply "
        "restores the journal's instead"))] = None
    travel_feed_mm_per_min: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "feed of the X, Y and lift moves, mm/min; none moves them with G0 (rapid)"))] = None
    turn_feed_deg_per_min: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "feed of the turns, degrees/min; none turns with G0 (rapid)"))] = None
    baudrate: Baudrate = 115200
    timeout_s: TimeoutS = 2.0
    motion_timeout_s: Annotated[float, Field(gt=0, description=(
        "how long one leg (travel to a screw, or a turn) may take until Idle, seconds"))] = 30.0
    poll_interval_s: Annotated[float, Field(gt=0, description=(
        "status polling period while the gantry moves, seconds"))] = 0.002
    startup_s: StartupS = 2.0
    home_timeout_s: HomeTimeoutS = 120.0
