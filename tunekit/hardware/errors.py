"""What can go wrong on a bench, each named so a person knows what happened and what to do.

Every error here is a ``TunekitError`` (exit code 1: a failure during a run). The message names the
instrument (its resource or URL), what was sent, what came back, and says whether the unit was left
still. ``resumable`` tells a caller (``tunekit apply``) that reconnecting and going on is safe.
"""

from __future__ import annotations

from tunekit.errors import TunekitError


class HardwareError(TunekitError):
    """A bench instrument failed during a run."""

    exit_code = 1
    resumable = True


class BenchConfigError(TunekitError):
    """A bench description (``[hardware]`` table) that cannot work; invalid input, exit code 2."""


# -- VNA ------------------------------------------------------------------------------------------


class VnaError(HardwareError):
    """The network analyzer failed."""


class VnaConnectionError(VnaError):
    """The VNA could not be reached, or the connection dropped."""


class VnaTimeoutError(VnaError):
    """The VNA did not answer within the timeout (a stalled sweep, a lost reply)."""


class VnaBlockError(VnaError):
    """A binary data block that is garbled, truncated or of the wrong size."""


class VnaStateError(VnaError):
    """The instrument sweeps otherwise than it was set up to (grid, sweep type, IF bandwidth, correction).

    Attributes:
        checks: ``{name: {"asked": ..., "read_back": ...}}`` of each setting that differs.
    """

    def __init__(self, message: str, checks: dict | None = None):
        self.checks = dict(checks or {})
        super().__init__(message)


class VnaInstrumentError(VnaError):
    """The VNA reported errors in its queue (``SYST:ERR?``).

    Attributes:
        errors: ``[(code, text), ...]`` as the instrument reported them.
    """

    def __init__(self, message: str, errors: list[tuple[int, str]]):
        self.errors = list(errors)
        super().__init__(message)


# -- robot ----------------------------------------------------------------------------------------

GRBL_ALARMS = {
    1: "hard limit triggered; position is likely lost, re-home the robot",
    2: "soft limit: a motion target exceeds machine travel (position retained)",
    3: "reset while in motion; position is likely lost, re-home the robot",
    4: "probe fail: the probe is not in the expected initial state",
    5: "probe fail: the probe did not contact the workpiece",
    6: "homing fail: reset during the homing cycle",
    7: "homing fail: safety door opened during homing",
    8: "homing fail: pull off did not clear the limit switch",
    9: "homing fail: could not find the limit switch",
    10: "homing fail: second dual-axis limit switch failed",
}

GRBL_ERRORS = {
    1: "a G-code word has no letter",
    2: "a numeric value is missing or malformed",
    3: "the '$' system command is not recognised or supported",
    8: "'$' command only valid when idle",
    9: "G-code locked out during alarm or jog state (unlock with $X after checking the unit)",
    15: "jog target exceeds machine travel",
    20: "unsupported or invalid G-code command",
    22: "feed rate has not been set",
    24: "two G-code commands that need axis words in one block",
    33: "the motion target is invalid",
}


class RobotError(HardwareError):
    """The screw robot failed."""


class RobotConnectionError(RobotError):
    """The robot could not be reached, or the connection dropped."""


class RobotTimeoutError(RobotError):
    """The robot did not answer, or a move did not complete, within the timeout."""


class RobotAlarmError(RobotError):
    """The robot raised an alarm (GRBL ``ALARM:n``) and stopped; it locks motion until cleared.

    Attributes:
        code: the alarm number, or None when only the ``Alarm`` state was seen.
    """

    def __init__(self, message: str, code: int | None = None):
        self.code = code
        super().__init__(message)


class RobotRefusedError(RobotError):
    """The robot refused a command (GRBL ``error:n``); nothing moved.

    Attributes:
        code: the error number.
        command: the line refused.
    """

    def __init__(self, message: str, code: int | None, command: str):
        self.code, self.command = code, command
        super().__init__(message)


# -- safety ---------------------------------------------------------------------------------------


class SoftLimitError(HardwareError):
    """A move asked to leave the bench's soft limits, with ``on_limit = "stop"``; nothing moved."""


class MotionStoppedError(HardwareError):
    """Motion was stopped on request (Ctrl-C, ``stop()``); the robot is held still."""


def grbl_alarm_text(code: int | None) -> str:
    if code is None:
        return "the robot is in the Alarm state"
    return f"ALARM:{code} ({GRBL_ALARMS.get(code, 'unknown alarm code')})"


def grbl_error_text(code: int | None) -> str:
    return f"error:{code} ({GRBL_ERRORS.get(code, 'unknown error code') if code is not None else 'no code'})"
