"""``coupling-deviation``: what the extraction says is off, as features a learner can read."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, Sweep
from tunekit.observations.base import Observation
from tunekit.observations.params import CouplingDeviationParams
from tunekit.registry import validate_params

if TYPE_CHECKING:
    from tensordict import TensorDict


class CouplingDeviation(Observation):
    """Normalised deviation of the extracted coupling matrix from the design.

    Every step the sweep (S11 and S21, S22 when measured) is fitted by the coupling-matrix
    extraction (``tunekit.filters.extraction``, started from the design), and the features are
    ``(M_extracted - M_design) / scale`` over the topology's entries: each resonator's self coupling
    first, then the couplings, clipped to ``[-clip, clip]``. A screw whose resonator or iris is off
    shows as one large feature, which a raw S11 curve does not say. With ``residual`` the last
    feature is ``log10`` of the fit's residual in noise units (high: the extraction is not to be
    trusted); with ``screw_moves`` the screw moves since the episode start follow.

    Keyword parameters: the fields of ``CouplingDeviationParams`` (``tunekit list observation`` shows them).
    """

    Params = CouplingDeviationParams

    def __init__(self, **params: Any):
        p = validate_params(CouplingDeviationParams, params, self.key)
        self.scale = p.scale
        self.clip = p.clip
        self.residual = p.residual
        self.screw_moves = p.screw_moves
        self.noise_db, self.noise_deg = p.noise_db, p.noise_deg
        self.iterations = p.iterations
        self.model = None

    def setup(self, filter_model: FilterModel, units: TensorDict, generator: torch.Generator) -> None:
        from tunekit.filters.diagnose import require_coupling_model
        from tunekit.filters.extraction import NoiseModel, Topology

        try:
            self.model = require_coupling_model(filter_model, self.key)
        except TunekitError as exc:
            raise TunekitError(f"{self.key} (coupling-deviation): {exc}") from None
        self.topology = Topology.of_design(filter_model.design)
        self._design = torch.as_tensor(filter_model.design, dtype=torch.float64)
        self._noise = NoiseModel(self.noise_db, self.noise_deg)
        self._q = float(getattr(filter_model, "values", {}).get("q_unloaded", float("inf")))
        self.num_screws = filter_model.num_screws
        self.dim = len(self.topology.entries) + int(self.residual) + (self.num_screws if self.screw_moves else 0)

    def feature_names(self) -> list[str]:
        """Names of the features, in order."""
        names = self.topology.names()
        if self.residual:
            names.append("log10_residual")
        if self.screw_moves:
            names += [f"move_{name}" for name in self.model.screw_names]
        return names

    def __call__(self, sweep: Sweep, screw_moves: torch.Tensor) -> torch.Tensor:
        from tunekit.filters.extraction import extract

        if self.model is None:
            raise TunekitError(f"{self.key} (coupling-deviation): set up by an environment first (it needs the filter's design)")
        if sweep.s21 is None:
            raise TunekitError(f"{self.key} (coupling-deviation): the filter model gives no S21; the extraction needs a 2-port sweep")
        plan = self.model.plan
        fit = extract(sweep.frequencies_mhz, sweep.s11, sweep.s21, sweep.s22, passband_mhz=(plan.f1_mhz, plan.f2_mhz),
                      design=self.model.design, q_unloaded=self._q, topology=self.topology, noise=self._noise,
                      iterations=self.iterations)
        deviation = (self.topology.values(fit.matrix) - self.topology.values(self._design)) / self.scale
        parts = [deviation.clamp(-self.clip, self.clip)]
        if self.residual:
            parts.append(torch.log10(fit.residual.clamp_min(1e-6))[:, None])
        if self.screw_moves:
            parts.append(screw_moves.to(deviation))
        dtype = sweep.s11.real.dtype
        return torch.cat(parts, dim=1).to(device=sweep.s11.device, dtype=dtype)
