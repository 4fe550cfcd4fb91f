"""A tiny filter model for env tests: closed-form, fast, with a known tuned position per unit.

In-band |S11| = distance of the screws from the unit's tuned position / 3 (floored), so the spec
(S11 <= -20 dB) holds exactly when the screws are within 0.3 of z* (Euclidean; S11 never
goes below -80 dB, so ``return_loss_db = 90`` makes the spec unreachable); out of band the
curve rises to 0 dB. Unit ``seed`` puts z* at ``0.1 * ((seed * (k + 1)) % 7 - 3)`` on screw k.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from tunekit.filters.base import FilterModel, Spec, Sweep


class ToyFilter(FilterModel):
    def __init__(self, num_screws: int = 3, low: float = -3.0, high: float = 3.0, num_points: int = 41, return_loss_db: float = 20.0):
        self.num_screws = num_screws
        self.screw_names = [f"z{k}" for k in range(num_screws)]
        self.screw_low = torch.full((num_screws,), low)
        self.screw_high = torch.full((num_screws,), high)
        self.frequencies_mhz = torch.linspace(90.0, 110.0, num_points)
        self.spec = Spec(passband_mhz=(95.0, 105.0), return_loss_db=return_loss_db)
        self.device = torch.device("cpu")
        self.dtype = torch.float32
        self.measure_calls = 0

    def units(self, seeds: torch.Tensor) -> TensorDict:
        seeds = torch.as_tensor(seeds, dtype=torch.int64).reshape(-1)
        k = torch.arange(self.num_screws)
        tuned = 0.1 * (((seeds[:, None] * (k + 1)) % 7) - 3).to(torch.float32)
        return TensorDict({"seed": seeds, "tuned_screws": tuned}, batch_size=[seeds.numel()])

    def measure(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        self.measure_calls += 1
        distance = (screws - units["tuned_screws"]).norm(dim=1, keepdim=True)
        inband = (distance / 3.0).clamp(1e-4, 1.0)
        f = self.frequencies_mhz
        edge = ((f - 100.0).abs() - 5.0).clamp_min(0.0) / 5.0  # 0 in band, 1 at the sweep edges
        s11 = inband + (1.0 - inband) * edge[None, :]
        return Sweep(f, s11.to(torch.complex64))

    def tuned_screws(self, units: TensorDict) -> torch.Tensor:
        return units["tuned_screws"].clone()
