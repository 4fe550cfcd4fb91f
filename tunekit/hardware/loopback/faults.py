"""Fault-injection switches of a loopback instrument, shared by the VNA and robot servers."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import ClassVar


@dataclass
class FaultSwitches:
    """Counters of faults to inject: a switch armed ``times`` fires that many times, then stays off.

    Subclasses declare one int field per fault and list them in ``SWITCHES``; ``fired`` records
    every fault as it fires. Thread-safe: the server's handler threads ``take`` while a test ``arm``s.
    """

    INSTRUMENT: ClassVar[str] = "instrument"
    SWITCHES: ClassVar[tuple[str, ...]] = ()
    fired: list[str] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def arm(self, name: str, times: int = 1) -> None:
        if name not in self.SWITCHES:
            raise ValueError(f"unknown {self.INSTRUMENT} fault {name!r}; faults: {', '.join(self.SWITCHES)}")
        with self._lock:
            setattr(self, name, int(times))

    def take(self, name: str) -> bool:
        """True (and one fewer left) if the fault ``name`` is armed."""
        with self._lock:
            left = getattr(self, name)
            if left > 0:
                setattr(self, name, left - 1)
                self.fired.append(name)
                return True
            return False

    def clear(self) -> None:
        with self._lock:
            for name in self.SWITCHES:
                setattr(self, name, 0)
