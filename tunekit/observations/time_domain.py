"""The time-domain response of S11 (Dishal's method), the technician's view of which screw is off.

Transforming S11 over a band around the passband into the time domain (band-pass mode: the
spectrum is shifted to the centre frequency ``f0`` and tapered) gives the reflection of the
filter as a function of delay. Each resonator shows at its own delay, in order from the input
port: a mistuned resonator fills in its null, a wrong coupling changes the height of the peak
between two nulls (Dishal 1951; Ness 1998 on group delay). A policy that reads the response at
gated delays sees which part of the filter is off, where |S11| in dB over frequency mixes every
screw into every point.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, Sweep, db
from tunekit.observations.base import Observation
from tunekit.observations.params import S11TimeDomainParams
from tunekit.registry import validate_params

if TYPE_CHECKING:
    from tensordict import TensorDict


class S11TimeDomain(Observation):
    """S11 at gated delays: the tapered inverse Fourier transform of complex S11 around the band.

    With ``f0`` and ``B`` the passband's centre and width (MHz), the band holds the sweep points
    within ``f0 +- band_bandwidths * B / 2``; with taper ``w`` over them,
    ``h(t) = sum_k w_k S11(f_k) exp(j 2 pi (f_k - f0) t) / sum_k w_k`` at ``num_delays`` delays
    evenly from 0 to ``max_delay_bandwidths / B`` (one matrix product per batch, no FFT grid).

    Features, in this order: ``db_scale * 20 log10 |h(t)|`` (floored at ``floor_db``) at each
    delay; with ``complex_response`` the real and imaginary parts of ``h(t) / |h|_max`` over the
    delays (the phase between nulls); with ``sweep`` also the measured sweep as ``s11-db`` gives
    it with ``complex_s11`` and ``s21`` (``none``: only the time domain); with ``screw_moves`` the
    screw moves since the episode start.

    Keyword parameters: the fields of ``S11TimeDomainParams`` (``tunekit list observation`` shows them).
    """

    reads_phase = True  # a cable delay shifts h(t) in delay

    Params = S11TimeDomainParams

    def __init__(self, **params: Any):
        p = validate_params(S11TimeDomainParams, params, self.key)
        band_bandwidths, num_delays, max_delay_bandwidths, floor_db = (
            p.band_bandwidths, p.num_delays, p.max_delay_bandwidths, p.floor_db)
        if band_bandwidths <= 0:
            raise TunekitError(f"{self.key}.band_bandwidths = {band_bandwidths}: must be > 0 (the band is this many passband widths)")
        if num_delays < 2:
            raise TunekitError(f"{self.key}.num_delays = {num_delays}: must be at least 2")
        if max_delay_bandwidths <= 0:
            raise TunekitError(f"{self.key}.max_delay_bandwidths = {max_delay_bandwidths}: must be > 0")
        if floor_db >= 0:
            raise TunekitError(f"{self.key}.floor_db = {floor_db}: must be below 0 dB")
        self.band_bandwidths = band_bandwidths
        self.num_delays = num_delays
        self.max_delay_bandwidths = max_delay_bandwidths
        self.taper = p.taper
        self.complex_response = p.complex_response
        self.sweep = p.sweep
        self.screw_moves = p.screw_moves
        self.db_scale = p.db_scale
        self.floor_db = floor_db
        self.index: torch.Tensor | None = None  # (W,) band points of the sweep
        self.kernel: torch.Tensor | None = None  # (W, D) complex: taper * phase / sum(taper)
        self.delays_us: torch.Tensor | None = None  # (D,)
        self.dim = 0

    def setup(self, filter_model: FilterModel, units: TensorDict, generator: torch.Generator) -> None:
        self._build(filter_model.frequencies_mhz, filter_model.spec.passband_mhz)
        m = filter_model.num_screws
        sweep_dim = {"none": 0, "s11-db": self.index_all, "complex": 6 * self.index_all}[self.sweep]
        self.dim = self.num_delays * (3 if self.complex_response else 1) + sweep_dim + (m if self.screw_moves else 0)

    def _build(self, frequencies_mhz: torch.Tensor, passband_mhz: tuple[float, float]) -> None:
        f = frequencies_mhz.detach().to("cpu", torch.float64)
        f1, f2 = (float(v) for v in passband_mhz)
        f0, width = 0.5 * (f1 + f2), f2 - f1
        inside = ((f - f0).abs() <= 0.5 * self.band_bandwidths * width + 1e-9).nonzero().squeeze(1)
        if inside.numel() < 8:
            raise TunekitError(
                f"{self.key}.band_bandwidths = {self.band_bandwidths}: the band {f0 - 0.5 * self.band_bandwidths * width:g}-"
                f"{f0 + 0.5 * self.band_bandwidths * width:g} MHz holds {inside.numel()} sweep points; it needs at least 8 "
                f"(widen the band or sweep more points)"
            )
        w = inside.numel()
        if self.taper == "kaiser":
            taper = torch.kaiser_window(w, periodic=False, beta=6.0, dtype=torch.float64)
        elif self.taper == "hann":
            taper = torch.hann_window(w + 2, periodic=False, dtype=torch.float64)[1:-1]
        else:
            taper = torch.ones(w, dtype=torch.float64)
        delays_us = torch.linspace(0.0, self.max_delay_bandwidths / width, self.num_delays, dtype=torch.float64)
        phase = 2.0 * math.pi * (f[inside] - f0)[:, None] * delays_us[None, :]  # MHz * us = cycles
        self.index = inside
        self.index_all = int(f.numel())
        self.kernel = (taper[:, None] * torch.polar(torch.ones_like(phase), phase)) / taper.sum()
        self.delays_us = delays_us

    def response(self, sweep: Sweep) -> torch.Tensor:
        """``(n, D)`` complex time response ``h(t)`` at ``delays_us``."""
        if self.kernel is None:
            raise TunekitError(f"{self.key}: the time-domain observation reads the spec's passband; call setup(filter_model, ...) first")
        s11 = sweep.s11[:, self.index.to(sweep.s11.device)]
        return s11 @ self.kernel.to(s11.device, s11.dtype)

    def __call__(self, sweep: Sweep, screw_moves: torch.Tensor) -> torch.Tensor:
        h = self.response(sweep)
        magnitude = h.abs()
        level_db = (20.0 * torch.log10(magnitude.clamp_min(1e-15))).clamp_min(self.floor_db)
        parts = [level_db * self.db_scale]
        if self.complex_response:
            unit = h / magnitude.amax(dim=1, keepdim=True).clamp_min(1e-15)
            parts += [unit.real, unit.imag]
        if self.sweep != "none":
            parts.append(sweep.s11_db() * self.db_scale)
            if self.sweep == "complex":
                if sweep.s21 is None:
                    raise TunekitError(f"{self.key}.sweep = 'complex' needs S21, but the filter model gives none; use 's11-db'")
                parts += [sweep.s11.real, sweep.s11.imag, db(sweep.s21) * self.db_scale, sweep.s21.real, sweep.s21.imag]
        if self.screw_moves:
            parts.append(screw_moves.to(parts[0].dtype))
        return torch.cat([p.to(parts[0].dtype) for p in parts], dim=1)
