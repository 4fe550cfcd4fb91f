"""The frequency plan of a bandpass filter: passband, sweep and the lowpass-to-bandpass mapping.

Kept apart from the response and the synthesis because both use it: the synthesis needs
transmission zeros in normalised units, the response needs the sweep in normalised units, and the
spec needs the passband in MHz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from tunekit.filters.base import RejectionMask, Spec
from tunekit.filters.response import normalised_frequency


@dataclass(frozen=True)
class FrequencyPlan:
    """Passband edges and a linear VNA sweep, MHz.

    Attributes:
        f1_mhz: lower passband edge (maps to lam = -1).
        f2_mhz: upper passband edge (maps to lam = +1).
        start_mhz: first sweep point.
        stop_mhz: last sweep point.
        num_points: sweep points.
    """

    f1_mhz: float
    f2_mhz: float
    start_mhz: float
    stop_mhz: float
    num_points: int

    @classmethod
    def from_centre(cls, centre_mhz: float, bandwidth_mhz: float, span_mhz: float, num_points: int) -> "FrequencyPlan":
        """A plan from the geometric centre ``f0 = sqrt(f1 f2)`` and the bandwidth ``f2 - f1``.

        The sweep is centred on the middle of the passband, ``span_mhz`` wide.
        """
        f1 = -bandwidth_mhz / 2 + math.sqrt(bandwidth_mhz**2 / 4 + centre_mhz**2)
        return cls.from_edges(f1, f1 + bandwidth_mhz, span_mhz, num_points)

    @classmethod
    def from_edges(cls, f1_mhz: float, f2_mhz: float, span_mhz: float, num_points: int) -> "FrequencyPlan":
        mid = 0.5 * (f1_mhz + f2_mhz)
        return cls(f1_mhz, f2_mhz, mid - span_mhz / 2, mid + span_mhz / 2, num_points)

    @property
    def centre_mhz(self) -> float:
        """Geometric centre ``f0 = sqrt(f1 f2)``."""
        return math.sqrt(self.f1_mhz * self.f2_mhz)

    @property
    def bandwidth_mhz(self) -> float:
        return self.f2_mhz - self.f1_mhz

    @property
    def fractional_bandwidth(self) -> float:
        """``FBW = BW / f0``."""
        return self.bandwidth_mhz / self.centre_mhz

    def frequencies_mhz(self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> torch.Tensor:
        """``(P,)`` sweep points, computed in float64 then cast."""
        f = torch.linspace(self.start_mhz, self.stop_mhz, self.num_points, dtype=torch.float64)
        return f.to(dtype=dtype, device=device)

    def lam(self, frequencies_mhz: torch.Tensor | float) -> torch.Tensor | float:
        """Normalised frequency of MHz values: ``(f0/BW)(f/f0 - f0/f)``."""
        if isinstance(frequencies_mhz, torch.Tensor):
            return normalised_frequency(frequencies_mhz, self.f1_mhz, self.f2_mhz)
        return float(normalised_frequency(torch.tensor(float(frequencies_mhz), dtype=torch.float64), self.f1_mhz, self.f2_mhz))

    def mhz(self, lam: float) -> float:
        """Inverse mapping: the positive frequency whose normalised frequency is ``lam``."""
        f0, ratio = self.centre_mhz, lam * self.bandwidth_mhz / self.centre_mhz
        # f/f0 - f0/f = ratio  ->  (f/f0)^2 - ratio (f/f0) - 1 = 0
        return f0 * (ratio + math.sqrt(ratio * ratio + 4.0)) / 2.0

    def spec(
        self,
        return_loss_db: float,
        insertion_loss_db: float | None = None,
        rejection: list[tuple[float, float, float]] | None = None,
    ) -> Spec:
        """The spec over this passband; ``rejection`` holds ``(start_mhz, stop_mhz, rejection_db)``."""
        masks = tuple(RejectionMask(float(a), float(b), float(r)) for a, b, r in (rejection or ()))
        return Spec((self.f1_mhz, self.f2_mhz), return_loss_db, insertion_loss_db, masks)
