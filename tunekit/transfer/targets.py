"""Target units: a new individual of the trained filter type, seen through its own screws.

The paper built its new unit by scaling each screw of the trained one by a factor
(0.5, 1.0, 1.5, 0.25). ``TargetFilter`` generalises that construction: a ``FilterModel`` wrapper
whose screw positions ``z`` (new-unit coordinates) drive the base model at ``T(z)``:

    y_k    = factors_k * z_k + shift_k                                  (affine part)
    T(z)_k = y_k + w_k (r_k / pi) sin(pi (y_k - c_k) / r_k),  w_k = +-warp  (nonlinear part)

with ``c_k`` and ``r_k`` the centre and half-width of the base screw range, the sign of ``w_k``
alternating from screw to screw. For ``warp < 1`` each ``T_k`` is strictly monotone and maps the
base range onto itself (the sine vanishes at both edges), so the new screw range is simply the
affine preimage of the base range: a random placement on the new unit is a random placement on
the base unit, and every base state, the tuned one included, is reachable.

Deviations beyond the screw gearing come from the base model itself: ``unit_seed`` picks another
individual (other tuned positions, sensitivities and coupling errors from the coupling-matrix
manufacturing draw), and ``noise_db`` adds VNA trace noise to every measurement.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from tunekit.errors import TunekitError
from tunekit.settings import TargetSettings
from tunekit.filters.base import FilterModel, Sweep


class TargetFilter(FilterModel):
    """A base filter model driven through the screw transform ``T`` (see the module docstring).

    Units are the base model's (``units(seeds)`` passes through), so an environment on the target
    tunes ``[transfer.target].unit_seed`` like any other unit.

    Args:
        base: the filter model of the trained (old) unit's type.
        factors: ``(m,)`` per-screw scale; None for 1.
        shift: ``(m,)`` per-screw offset, base screw units; None for 0.
        warp: nonlinear warp strength in [0, 1).
        noise_db: trace noise floor in dB (complex Gaussian noise of that RMS level), None for none.
        noise_seed: seed of the noise draws.
    """

    def __init__(
        self,
        base: FilterModel,
        factors: list[float] | None = None,
        shift: list[float] | None = None,
        warp: float = 0.0,
        noise_db: float | None = None,
        noise_seed: int = 0,
    ):
        m = base.num_screws
        for name, values in (("factors", factors), ("shift", shift)):
            if values is not None and len(values) != m:
                raise TunekitError(
                    f"transfer.target.{name} has {len(values)} values, but the filter has {m} screws "
                    f"({', '.join(base.screw_names)}); give one per screw"
                )
        if factors is not None and any(f == 0 for f in factors):
            raise TunekitError(f"transfer.target.factors {factors}: a factor of 0 makes its screw do nothing")
        if not 0.0 <= warp < 1.0:
            raise TunekitError(f"transfer.target.warp = {warp}: must lie in [0, 1) (1 or more is not monotone)")
        self.base = base
        self.device, self.dtype = base.device, base.dtype
        self.num_screws, self.screw_names = m, list(base.screw_names)
        self.frequencies_mhz, self.spec = base.frequencies_mhz, base.spec
        d64 = dict(dtype=torch.float64, device=self.device)
        self.factors = torch.tensor(factors if factors is not None else [1.0] * m, **d64)
        self.shift = torch.tensor(shift if shift is not None else [0.0] * m, **d64)
        self.warp = float(warp)
        self.warp_signs = torch.tensor([1.0 if k % 2 == 0 else -1.0 for k in range(m)], **d64)
        base_low, base_high = base.screw_low.to(**d64), base.screw_high.to(**d64)
        self.centre, self.half_width = 0.5 * (base_low + base_high), 0.5 * (base_high - base_low)
        ends = torch.stack(((base_low - self.shift) / self.factors, (base_high - self.shift) / self.factors))
        self.screw_low = ends.min(dim=0).values.to(self.dtype)
        self.screw_high = ends.max(dim=0).values.to(self.dtype)
        self.noise_rms = None if noise_db is None else 10.0 ** (noise_db / 20.0)
        self.noise_generator = torch.Generator(device=self.device).manual_seed(int(noise_seed))

    @classmethod
    def from_settings(cls, base: FilterModel, settings: TargetSettings, noise_seed: int = 0) -> "TargetFilter":
        return cls(base, settings.factors, settings.shift, settings.warp, settings.noise_db, noise_seed)

    # -- the screw transform -------------------------------------------------------------------
    def _warp_offset(self, y: torch.Tensor) -> torch.Tensor:
        w = self.warp * self.warp_signs
        return w * (self.half_width / math.pi) * torch.sin(math.pi * (y - self.centre) / self.half_width)

    def to_base(self, screws: torch.Tensor) -> torch.Tensor:
        """``(n, m)`` base-unit screw positions ``T(z)`` equivalent to new-unit positions ``z``."""
        z = torch.as_tensor(screws, device=self.device).to(torch.float64)
        y = self.factors * z + self.shift
        return (y + self._warp_offset(y) if self.warp else y).to(self.dtype)

    def from_base(self, screws: torch.Tensor, iterations: int = 60) -> torch.Tensor:
        """``(n, m)`` new-unit positions ``T^-1(x)``: the exact inverse of ``to_base`` (bisection on the
        monotone warp, whose offset is at most ``warp * r / pi``)."""
        x = torch.as_tensor(screws, device=self.device).to(torch.float64)
        if self.warp:
            reach = self.warp * self.half_width / math.pi
            low, high = x - reach, x + reach
            for _ in range(iterations):
                mid = 0.5 * (low + high)
                above = mid + self._warp_offset(mid) > x
                high, low = torch.where(above, mid, high), torch.where(above, low, mid)
            y = 0.5 * (low + high)
        else:
            y = x
        return ((y - self.shift) / self.factors).to(self.dtype)

    def gear(self) -> torch.Tensor:
        """``(m,)`` the largest ``|dz_new / dz_base|`` of each screw: how far a base move stretches."""
        return (1.0 / (self.factors.abs() * (1.0 - self.warp))).to(self.dtype)

    # -- FilterModel ---------------------------------------------------------------------------
    def units(self, seeds: torch.Tensor) -> TensorDict:
        return self.base.units(seeds)

    def measure(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        sweep = self.base.measure(self.to_base(screws), units)
        if self.noise_rms is None:
            return sweep
        return Sweep(sweep.frequencies_mhz, self._noisy(sweep.s11), self._noisy(sweep.s21), self._noisy(sweep.s22))

    def _noisy(self, s: torch.Tensor | None) -> torch.Tensor | None:
        if s is None:
            return None
        real = torch.randn(s.shape, generator=self.noise_generator, device=self.device, dtype=s.real.dtype)
        imag = torch.randn(s.shape, generator=self.noise_generator, device=self.device, dtype=s.real.dtype)
        return s + (self.noise_rms / math.sqrt(2.0)) * torch.complex(real, imag)

    def tuned_screws(self, units: TensorDict) -> torch.Tensor | None:
        tuned = self.base.tuned_screws(units)
        return None if tuned is None else self.from_base(tuned)

    def describe(self) -> dict:
        """The construction, for ``summary.json``."""
        return {
            "factors": self.factors.tolist(), "shift": self.shift.tolist(), "warp": self.warp,
            "noise_db": None if self.noise_rms is None else 20.0 * math.log10(self.noise_rms),
            "screw_low": self.screw_low.tolist(), "screw_high": self.screw_high.tolist(),
        }
