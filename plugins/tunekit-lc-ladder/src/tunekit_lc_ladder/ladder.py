"""A lumped LC ladder bandpass filter tuned by trimmer capacitors, computed by ABCD cascades.

Design: the Chebyshev lowpass prototype ``g_0 .. g_{N+1}`` (shunt element first) turned bandpass
by the exact transformation ``w -> (w0 / dw) (f / f0 - f0 / f)``, ``dw = BW / f0``:

- odd elements (shunt capacitors) become parallel LC resonators to ground:
  ``C_k = g_k / (Z0 w0 dw)``, ``L_k = Z0 dw / (w0 g_k)``;
- even elements (series inductors) become series LC resonators in the line:
  ``L_k = g_k Z0 / (w0 dw)``, ``C_k = dw / (w0 g_k Z0)``;
- the load is ``Z0 / g_{N+1}`` (``g_{N+1} = 1`` for odd N; an even-order Chebyshev needs the
  mismatched load, after its last, series, element ``g_{N+1}`` is a conductance).

Unlike a coupling matrix, this is no narrowband approximation: the response is exact at any
bandwidth (a wide band is visibly asymmetric), and the screws act on capacitances.

Screws: every resonator has a trimmer on its capacitor, ``C_k(z) = C_k,nom (1 + e_k + s_k z_k)``
(normalised screw ``z`` in [-3, 3]). A unit (seed) has its own capacitor errors ``e_k`` (uniform
within ``cap_tolerance``), inductor errors (``L_k (1 + l_k)``, uniform within
``inductor_tolerance``) and trimmer sensitivities ``s_k`` (``trimmer_sensitivity`` times a
log-normal factor of spread ``sensitivity_spread``). It is tuned where every resonator resonates
at f0 again, ``(1 + l_k)(1 + e_k + s_k z_k) = 1``, in closed form; the inductor errors it cannot
trim leave a small mismatch, as on a real board. Inductor loss: series resistance
``w L / q_inductor``.

ABCD cascade per frequency, batched over units ``(n, P)``; with port impedances ``Z1 = Z0`` and
``Z2`` the load::

    S11 = (A Z2 + B - C Z1 Z2 - D Z1) / den,   S21 = 2 sqrt(Z1 Z2) / den,
    S22 = (-A Z2 + B - C Z1 Z2 + D Z1) / den,  den = A Z2 + B + C Z1 Z2 + D Z1
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDict

from tunekit.errors import TunekitError
from tunekit.filters import FilterModel, Spec, Sweep
from tunekit.filters.synthesis import chebyshev_g_values  # the lowpass prototype, shared with the core
from tunekit.registry import validate_params

from tunekit_lc_ladder.params import LCLadderParams

_MASK32 = 0xFFFFFFFF


def _uniform(seeds: torch.Tensor, stream: int, count: int) -> torch.Tensor:
    """``(n, count)`` floats in [0, 1), a counter-based hash of (seed, stream, index): batched, and the
    same for a seed whatever else is in the batch."""
    index = torch.arange(count, dtype=torch.int64, device=seeds.device)
    x = (seeds[:, None] * 0x9E3779B1 + stream * 0x85EBCA77 + index[None, :] * 0xC2B2AE3D + 0x27D4EB2F) & _MASK32
    for multiplier in (0x7FEB352D, 0x846CA68B, 0x7FEB352D):
        x = ((x ^ (x >> 16)) * multiplier) & _MASK32
    x = x ^ (x >> 15)
    return x.to(torch.float64) / 2.0**32


class LCLadderFilter(FilterModel):
    """A lumped LC ladder bandpass filter (Chebyshev) with a trimmer capacitor on every resonator.

    Shunt parallel-LC and series-LC resonators alternate; the response comes from ABCD cascades,
    exact at any bandwidth. Each unit (seed) has its own capacitor and inductor errors and trimmer
    sensitivities; it is tuned where every resonator resonates at the centre frequency again.
    """

    Params = LCLadderParams

    def __init__(self, *, dtype: str = LCLadderParams.model_fields["dtype"].default, device: str | torch.device = "cpu",
                 **params: Any):
        # dtype is named so that a caller may set it at build time (tunekit response builds in float64)
        p = validate_params(LCLadderParams, {**params, "dtype": dtype}, "filter")
        order, centre_mhz, bandwidth_mhz = p.order, p.centre_mhz, p.bandwidth_mhz
        design_return_loss_db, return_loss_db, span_mhz, num_points = (p.design_return_loss_db, p.return_loss_db,
                                                                       p.span_mhz, p.num_points)
        impedance_ohm, q_inductor, trimmer_sensitivity = p.impedance_ohm, p.q_inductor, p.trimmer_sensitivity
        cap_tolerance, inductor_tolerance, sensitivity_spread = p.cap_tolerance, p.inductor_tolerance, p.sensitivity_spread
        screw_limit, dtype = p.screw_limit, p.dtype
        if return_loss_db > design_return_loss_db:
            raise TunekitError(f"filter (lc-ladder): return_loss_db {return_loss_db} exceeds design_return_loss_db "
                             f"{design_return_loss_db}: even a perfectly tuned unit would fail the spec")
        span = 2.0 * bandwidth_mhz if span_mhz is None else span_mhz
        f1 = -bandwidth_mhz / 2 + math.sqrt(bandwidth_mhz**2 / 4 + centre_mhz**2)
        f2 = f1 + bandwidth_mhz
        middle = (f1 + f2) / 2
        if middle - span / 2 <= 0:
            raise TunekitError(f"filter (lc-ladder): span_mhz {span} reaches below 0 MHz around the passband {f1:.4g}-{f2:.4g} MHz")
        # worst tuned position: the trimmer must reach it from any manufactured unit
        worst = (1 / (1 - inductor_tolerance) - 1 + cap_tolerance) / (trimmer_sensitivity * math.exp(-3 * sensitivity_spread))
        if worst >= screw_limit:
            raise TunekitError(f"filter (lc-ladder): a unit may need a trimmer at {worst:.2f} screw units, beyond screw_limit "
                             f"{screw_limit}; raise trimmer_sensitivity or screw_limit, or lower the tolerances")
        self.device = torch.device(device)
        self.dtype = torch.float64 if dtype == "float64" else torch.float32
        self.order = order
        self.num_screws = order
        self.screw_names = [f"C{k}" for k in range(1, order + 1)]
        self.screw_low = torch.full((order,), -screw_limit, dtype=self.dtype, device=self.device)
        self.screw_high = torch.full((order,), screw_limit, dtype=self.dtype, device=self.device)
        self._f64 = torch.linspace(middle - span / 2, middle + span / 2, num_points, dtype=torch.float64, device=self.device)
        self.frequencies_mhz = self._f64.to(self.dtype)
        self.spec = Spec(passband_mhz=(f1, f2), return_loss_db=return_loss_db)
        self.tolerances = (cap_tolerance, inductor_tolerance, sensitivity_spread, trimmer_sensitivity)

        g = chebyshev_g_values(order, design_return_loss_db).tolist()
        w0, dw, z0 = 2 * math.pi * centre_mhz * 1e6, bandwidth_mhz / centre_mhz, impedance_ohm
        self.shunt = [k % 2 == 1 for k in range(1, order + 1)]  # odd prototype elements are shunt resonators
        inductance = [z0 * dw / (w0 * g[k]) if k % 2 else g[k] * z0 / (w0 * dw) for k in range(1, order + 1)]
        capacitance = [g[k] / (z0 * w0 * dw) if k % 2 else dw / (w0 * g[k] * z0) for k in range(1, order + 1)]
        self.inductance_h = torch.tensor(inductance, dtype=torch.float64, device=self.device)
        self.capacitance_f = torch.tensor(capacitance, dtype=torch.float64, device=self.device)
        self.q_inductor = q_inductor
        # g_{N+1} is the load resistance after a shunt g_N, the load conductance after a series one
        self.port_ohm = (z0, z0 * g[order + 1] if order % 2 else z0 / g[order + 1])

    def units(self, seeds: torch.Tensor) -> TensorDict:
        """Units ``(n,)``: ``seed``, ``cap_error``, ``inductor_error``, ``sensitivity`` (each ``(n, N)``)."""
        seeds = torch.as_tensor(seeds, dtype=torch.int64, device=self.device).reshape(-1)
        cap_tol, ind_tol, spread, sensitivity = self.tolerances
        u = _uniform(seeds, 1, 4 * self.order).reshape(-1, 4, self.order)
        # a bounded log-normal: Box-Muller normal clipped at 3 sigma
        normal = torch.sqrt(-2 * torch.log1p(-u[:, 2])) * torch.cos(2 * math.pi * u[:, 3])
        return TensorDict(
            {
                "seed": seeds,
                "cap_error": cap_tol * (2 * u[:, 0] - 1),
                "inductor_error": ind_tol * (2 * u[:, 1] - 1),
                "sensitivity": sensitivity * torch.exp(spread * normal.clamp(-3, 3)),
            },
            batch_size=[seeds.shape[0]],
            device=self.device,
        )

    def measure(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        """Sweep of each unit at ``(n, N)`` trimmer positions (a batch-1 ``units`` serves every row)."""
        z = self.screw_positions(screws, "lc-ladder").to(torch.float64)
        c = self.capacitance_f * (1 + units["cap_error"] + units["sensitivity"] * z)  # (n, N)
        l = self.inductance_h * (1 + units["inductor_error"])  # noqa: E741
        w = 2 * math.pi * self._f64 * 1e6  # (P,)
        jw = 1j * w[None, None, :]
        zl = l[..., None] * jw + (l[..., None] * w / self.q_inductor)  # inductor with its loss, (n, N, P)
        zc = 1 / (c[..., None] * jw)
        n, p = z.shape[0], w.shape[0]
        one = torch.ones(n, p, dtype=torch.complex128, device=self.device)
        a, b, cc, d = one, torch.zeros_like(one), torch.zeros_like(one), one
        for k in range(self.order):
            if self.shunt[k]:
                y = 1 / zl[:, k] + 1 / zc[:, k]  # parallel LC to ground
                a, cc = a + b * y, cc + d * y
            else:
                series = zl[:, k] + zc[:, k]  # series LC in the line
                b, d = a * series + b, cc * series + d
        z1, z2 = self.port_ohm
        den = a * z2 + b + cc * z1 * z2 + d * z1
        s11 = (a * z2 + b - cc * z1 * z2 - d * z1) / den
        s21 = 2 * math.sqrt(z1 * z2) / den
        s22 = (-a * z2 + b - cc * z1 * z2 + d * z1) / den
        complex_dtype = torch.complex128 if self.dtype == torch.float64 else torch.complex64
        return Sweep(self.frequencies_mhz, s11.to(complex_dtype), s21.to(complex_dtype), s22.to(complex_dtype))

    def tuned_screws(self, units: TensorDict) -> torch.Tensor:
        """``(n, N)`` trimmer positions where every resonator resonates at f0 again."""
        z = (1 / (1 + units["inductor_error"]) - 1 - units["cap_error"]) / units["sensitivity"]
        return z.to(self.dtype)
