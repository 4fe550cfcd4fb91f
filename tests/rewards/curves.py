"""Hand-made S11 curves for reward tests: flat in-band levels and Chebyshev responses."""

from __future__ import annotations

import math

import torch

from tunekit.filters.base import Spec, Sweep

FREQUENCIES = torch.linspace(700.0, 780.0, 401, dtype=torch.float64)  # 0.2 MHz grid
SPEC = Spec(passband_mhz=(731.0, 747.0), return_loss_db=20.0)
CENTRE = 739.0


def flat(level_db: float, out_of_band_db: float = -0.5) -> torch.Tensor:
    """``(P,)`` |S11|: ``level_db`` inside the passband, ``out_of_band_db`` outside."""
    inband = SPEC.passband_mask(FREQUENCIES)
    db = torch.where(inband, torch.tensor(level_db, dtype=torch.float64), torch.tensor(out_of_band_db, dtype=torch.float64))
    return 10.0 ** (db / 20.0)


def chebyshev(centre_mhz: float = CENTRE, bandwidth_mhz: float = 16.0, order: int = 4, return_loss_db: float = 22.0) -> torch.Tensor:
    """``(P,)`` |S11| of an ideal Chebyshev band-pass centred at ``centre_mhz`` (ripple at -return_loss_db)."""
    x = (FREQUENCIES - centre_mhz) / (bandwidth_mhz / 2)
    inside = torch.cos(order * torch.acos(x.clamp(-1.0, 1.0)))
    outside = torch.cosh(order * torch.acosh(x.abs().clamp_min(1.0)))
    t = torch.where(x.abs() <= 1, inside, outside)
    ripple = 10 ** (-return_loss_db / 10)
    eps2 = ripple / (1 - ripple)
    s21_sq = 1 / (1 + eps2 * t**2)
    return torch.sqrt((1 - s21_sq).clamp_min(1e-30))


def sweep(*curves: torch.Tensor) -> Sweep:
    """One sweep holding the curves as units (rows)."""
    return Sweep(FREQUENCIES, torch.stack(curves).to(torch.complex128))


def db(level: torch.Tensor) -> torch.Tensor:
    return 20 * torch.log10(level)


assert math.isclose(float(FREQUENCIES[1] - FREQUENCIES[0]), 0.2, rel_tol=1e-9)
