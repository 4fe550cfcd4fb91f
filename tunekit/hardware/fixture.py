"""The fixture at the filter's port: its phase loading and delay, measured with a calibration standard.

A phase-reading policy learned the S11 phase behind one reference plane; a bench whose fixture
puts the plane elsewhere turns that phase by ``2 theta + 2 tau omega`` (``tunekit.filters.bench``).
With an open (or a short) at the filter's port 1 in place of the filter, the VNA reads
``S11 = Gamma * exp(-j (2 theta + 2 tau omega))`` with ``Gamma = +1`` (``-1``): a straight-line fit
of the unwrapped phase against ``omega`` gives ``2 tau`` (slope) and ``2 theta`` (intercept, so
``theta`` is known modulo 180 degrees, reported in (-90, 90]). This is what a VNA's "auto port
extension" does; the standard's own offset (an open's fringe capacitance, a short's offset
length) is taken as zero unless ``standard_delay_ps`` says otherwise.
"""

from __future__ import annotations

import datetime as _dt
from typing import Any

import numpy as np

from tunekit.hardware.errors import BenchConfigError

STANDARDS = {"open": 1.0, "short": -1.0}
#: a standard reflects (nearly) all: |S11| below this at any point means no standard is connected
MIN_REFLECTION = 0.8


def fit_fixture(frequencies_mhz: np.ndarray, s11: np.ndarray, standard: str = "open",
                standard_delay_ps: float = 0.0) -> dict[str, Any]:
    """``port_phase_deg``, ``cable_delay_ns`` and the fit's ``residual_deg`` from a sweep of a standard.

    Raises:
        BenchConfigError: an unknown standard, or a sweep that does not reflect like one.
    """
    if standard not in STANDARDS:
        raise BenchConfigError(f"fixture: unknown standard {standard!r}; use one of {', '.join(STANDARDS)}")
    f = np.asarray(frequencies_mhz, dtype=np.float64)
    gamma = np.asarray(s11, dtype=np.complex128)
    magnitude = np.abs(gamma)
    weakest = int(np.argmin(magnitude))
    if magnitude[weakest] < MIN_REFLECTION:
        raise BenchConfigError(
            f"fixture: |S11| is {magnitude[weakest]:.3f} at {f[weakest]:.3f} MHz, but an {standard} reflects nearly all "
            f"(|S11| >= {MIN_REFLECTION}); connect the {standard} at the filter's port 1 in place of the filter and "
            "measure again")
    omega = 2 * np.pi * f * 1e-3  # rad per ns
    phase = -np.unwrap(np.angle(gamma / STANDARDS[standard]))  # = 2 theta + 2 tau omega
    slope, intercept = np.polyfit(omega, phase, 1)
    residual = phase - (slope * omega + intercept)
    delay_ns = slope / 2 - standard_delay_ps * 1e-3
    theta = np.degrees(intercept / 2)
    theta = float((theta + 90.0) % 180.0 - 90.0)
    if theta == -90.0:
        theta = 90.0
    return {"port_phase_deg": theta, "cable_delay_ns": float(delay_ns), "standard": standard,
            "residual_deg": float(np.degrees(np.sqrt(np.mean(residual ** 2)))),
            "min_reflection": float(magnitude[weakest])}


def measure_fixture(bench, standard: str = "open", standard_delay_ps: float = 0.0) -> dict[str, Any]:
    """One sweep of a connected bench with ``standard`` at port 1, fitted (``fit_fixture``); journaled."""
    sweep = bench.measure()
    fit = fit_fixture(sweep.frequencies_mhz, sweep.s11, standard, standard_delay_ps)
    when = _dt.datetime.now().isoformat(timespec="seconds")
    fit["source"] = f"tunekit bench fixture, {standard} at port 1, {when}"
    if bench.journal is not None:
        bench.journal.record("note", text="fixture measured", **fit)
    return fit
