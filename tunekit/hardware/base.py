"""What a bench is made of, as the rest of tunekit sees it.

- ``Vna``: sets up a sweep once, then ``measure()`` takes one synchronised single sweep and returns
  complex S11 and S21 on its frequency grid.
- ``Robot``: moves screws by *relative* amounts (``move(deltas)`` returns once motion is complete),
  reports positions and limits, homes, stops.
- ``HardwareBackend`` (``tunekit.hardware.bench.Bench``): a VNA plus a robot behind the safety layer
  (soft limits, a maximum move per step, dry runs, a journal of every move and measurement). Its
  ``filter_model()`` is a ``FilterModel`` with one unit, so environments, policies, transfer
  mappings and classical tuners run on hardware unchanged.

Screw positions everywhere in this package are *normalised* screw units (the simulator's
[-3, +3] scale, `docs/physics.md` section "Screw model"); each robot converts to its own machine units.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from tunekit.errors import TunekitError


@dataclass
class VnaSweep:
    """One measurement.

    Attributes:
        frequencies_mhz: ``(P,)`` ascending.
        s11: ``(P,)`` complex reflection at port 1.
        s21: ``(P,)`` complex transmission, or None when the VNA measures S11 only.
        timings_s: where the time went: ``sweep`` (trigger until ``*OPC?`` answered), ``transfer``
            (trace reads), ``errors`` (``SYST:ERR?``), ``total``.
        attempts: 1 when the first try succeeded; more after reconnects.
    """

    frequencies_mhz: np.ndarray
    s11: np.ndarray
    s21: np.ndarray | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    attempts: int = 1


class Vna(ABC):
    """A vector network analyzer component (``[hardware.vna]``)."""

    role = "vna"

    @abstractmethod
    def connect(self) -> None:
        """Open the connection and set the sweep up; safe to call again after a failure."""

    @abstractmethod
    def close(self) -> None:
        """Close the connection (idempotent)."""

    @abstractmethod
    def measure(self) -> VnaSweep:
        """One synchronised single sweep: complex S11 (and S21) on ``frequencies_mhz``."""

    @property
    @abstractmethod
    def frequencies_mhz(self) -> np.ndarray:
        """``(P,)`` the sweep grid (known after ``connect()``)."""

    def describe(self) -> dict:
        """What to record about the instrument in the journal (identity, resource, settings)."""
        return {}


@dataclass
class RobotMove:
    """A completed relative move.

    Attributes:
        deltas: ``(m,)`` the move sent, normalised screw units.
        positions: ``(m,)`` positions read back after the move.
        duration_s: from sending the move until motion complete was seen.
    """

    deltas: np.ndarray
    positions: np.ndarray
    duration_s: float


class Robot(ABC):
    """A screw robot component (``[hardware.robot]``): one axis per screw."""

    role = "robot"
    num_screws: int
    screw_names: list[str]

    @abstractmethod
    def connect(self) -> None:
        """Open the connection and check the robot is ready (not in alarm)."""

    @abstractmethod
    def close(self) -> None:
        """Close the connection (idempotent); does not move anything."""

    def reconnect(self) -> None:
        """Close and connect again (after a dropped link)."""
        self.close()
        self.connect()

    @abstractmethod
    def positions(self) -> np.ndarray:
        """``(m,)`` screw positions now, normalised units."""

    @abstractmethod
    def move(self, deltas: np.ndarray) -> RobotMove:
        """Move every screw by ``deltas`` (``(m,)``, normalised units); returns when motion is complete."""

    @abstractmethod
    def home(self) -> np.ndarray:
        """Run the homing cycle; returns the positions after it."""

    @abstractmethod
    def stop(self) -> None:
        """Stop motion now (feed hold, then flush what was planned); must never raise on a dead link."""

    @classmethod
    def check_params(cls, params) -> list[str]:
        """Problems between parameters, found at recipe validation by building the robot (a robot's
        constructor connects nothing)."""
        try:
            cls(**{name: getattr(params, name) for name in type(params).model_fields})
        except TunekitError as exc:
            return [str(exc)]
        return []

    #: positions are counted from the moves made (a gantry's one screwdriver visits each screw), not
    #: read back per screw; such a robot starts from ``restore_positions`` (journal, or zero)
    dead_reckoned: bool = False

    def limits(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(low, high)`` travel of each screw the robot itself enforces, normalised units, if known."""
        return None

    def resolution(self) -> np.ndarray:
        """``(m,)`` the smallest position step each screw makes and reports, normalised units.

        A move or a position differing by less than this is the same move or position: the bench
        compares the robot's read-back with what it asked for to within this.
        """
        return np.full(self.num_screws, 1e-9)

    def restore_positions(self, positions: np.ndarray) -> None:
        """Take ``positions`` as where the screws stand (a dead-reckoned robot on resume)."""
        from tunekit.hardware.errors import BenchConfigError

        raise BenchConfigError(f"{type(self).__name__} reads its screw positions back from the controller, so they "
                               "cannot be set from a journal; only a dead-reckoned robot (gantry-robot) restores them")

    def describe(self) -> dict:
        return {}


class HardwareBackend(ABC):
    """A whole bench: measure a sweep, move screws by relative amounts, positions, limits, home, stop."""

    num_screws: int
    screw_names: list[str]

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def measure(self) -> VnaSweep: ...

    @abstractmethod
    def move(self, deltas: np.ndarray): ...

    @abstractmethod
    def positions(self) -> np.ndarray: ...

    @abstractmethod
    def limits(self) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def home(self) -> np.ndarray: ...

    @abstractmethod
    def stop(self) -> None: ...

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()
