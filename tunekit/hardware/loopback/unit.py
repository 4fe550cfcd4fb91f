"""The simulated filter on the loopback bench: one unit of a filter model, its screws on the robot."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import torch

from tunekit.filters.base import FilterModel


class LoopbackUnit:
    """One unit of ``model`` whose screw positions are read from the fake robot.

    Args:
        model: the filter model that gives the traces (a ``CouplingMatrixFilter`` on the bench).
        unit_seed: which unit (individual) of the model sits on the bench.
        screws: callable returning the ``(m,)`` normalised screw positions now (the robot's).
    """

    def __init__(self, model: FilterModel, unit_seed: int, screws: Callable[[], np.ndarray]):
        self.model = model
        self.unit_seed = int(unit_seed)
        self.units = model.units(torch.tensor([self.unit_seed], dtype=torch.int64))
        self.screws = screws
        self.frequencies_mhz = model.frequencies_mhz.detach().cpu().double().numpy()
        self._lock = threading.Lock()
        self.sweeps = 0
        #: the fixture between the VNA and both filter ports: (port phase loading deg, one-way delay ns)
        self.fixture: tuple[float, float] = (0.0, 0.0)
        #: a calibration standard ("open", "short") connected at port 1 in place of the filter, or None
        self.standard: str | None = None

    def tuned_screws(self) -> np.ndarray | None:
        tuned = self.model.tuned_screws(self.units)
        return None if tuned is None else tuned[0].detach().cpu().double().numpy()

    def sweep(self, frequencies_mhz: np.ndarray) -> dict[str, np.ndarray]:
        """Complex ``{'S11': (P,), 'S21': (P,), 'S22': (P,), 'S12': (P,)}`` at these frequencies.

        The model sweeps on its own grid; other grids are interpolated (re and im separately), and
        points outside the model's span hold the edge values.
        """
        screws = torch.as_tensor(np.asarray(self.screws(), dtype=np.float64)[None], dtype=self.model.dtype,
                                 device=self.model.device)
        with self._lock:
            sweep = self.model.measure(screws, self.units)
            self.sweeps += 1
        out: dict[str, np.ndarray] = {}
        for name, trace in (("S11", sweep.s11), ("S21", sweep.s21), ("S22", sweep.s22)):
            if trace is None:
                continue
            z = trace[0].detach().cpu().to(torch.complex128).numpy()
            out[name] = _resample(self.frequencies_mhz, z, frequencies_mhz)
        if "S21" in out:
            out["S12"] = out["S21"]  # a passive reciprocal filter
        if "S22" not in out:
            out["S22"] = out["S11"]
        if self.standard is not None:
            reflection = {"open": 1.0, "short": -1.0}[self.standard]
            out = {"S11": np.full(frequencies_mhz.shape, reflection, dtype=np.complex128),
                   "S21": np.zeros(frequencies_mhz.shape, dtype=np.complex128)}
            out["S12"], out["S22"] = out["S21"], out["S21"] + 1.0
        theta, tau = self.fixture
        if theta or tau:
            one_way = np.radians(theta) + tau * 2 * np.pi * np.asarray(frequencies_mhz, dtype=np.float64) * 1e-3
            turn = np.exp(-1j * 2 * one_way)  # the reflection passes the fixture twice, the transmission once per port
            out = {"S11": out["S11"] * turn, "S22": out["S22"] * turn, "S21": out["S21"] * turn, "S12": out["S12"] * turn}
        return out


def _resample(f_model: np.ndarray, z: np.ndarray, f: np.ndarray) -> np.ndarray:
    if f.shape == f_model.shape and np.allclose(f, f_model, rtol=0, atol=1e-9 * max(1.0, float(f_model[-1]))):
        return z.copy()
    return np.interp(f, f_model, z.real) + 1j * np.interp(f, f_model, z.imag)
