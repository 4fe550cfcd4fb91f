"""``model-tuner``: computer-aided tuning. Measure, extract the coupling matrix, turn the screws whose
entries are off, repeat.

Every step it reads the complex sweep (``observations["s11"]``, ``["s21"]``, ``["s22"]``, real and
imaginary parts), extracts
the coupling matrix (``tunekit.filters.extraction``, warm-started from the previous extraction plus
the predicted effect of the last move) and solves ``J dz = M_design - M_extracted`` over the entries
the screws target (each resonator's self coupling; each coupled iris's coupling). ``J`` starts as
the screw model's mean Jacobian (autograd through the simulator's ``matrix(screws, units)`` at the
tuned positions of seeded units, ``tunekit.filters.diagnose.screw_jacobian``) and, with ``broyden``,
is corrected after each move by Broyden's rank-one rule from the move made and the change
extracted (aggressive space mapping). A sweep the warm-started fit does not explain is fitted
again from a rational fit of the sweep (``rational_start``, ``tunekit.filters.rational``): a tuner
whose last move left the extraction's basin finds it again. Each screw moves at most one action per step, so a move
larger than ``step_size`` is travelled over several steps, re-aimed at every measurement.
Every measurement is one env step: its step counts compare one to one with any other agent's.

It needs the recipe's filter model (``EnvInfo.filter_model``: design, plan, screw model) and a
2-port sweep; on a bench the screws it turns are the bench's, the model is the recipe's simulator.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from tunekit.agents.base import Agent, EnvInfo
from tunekit.agents.params import ModelTunerParams
from tunekit.registry import validate_params
from tunekit.errors import TunekitError


class ModelTuner(Agent):
    """Computer-aided tuning by coupling-matrix extraction and the screw model's Jacobian."""

    learns = False

    Params = ModelTunerParams

    def __init__(self, *, device: str = "cpu", **params: Any):
        p = validate_params(ModelTunerParams, params, "agent")
        self.gain = p.gain
        self.broyden = p.broyden
        self.noise_db, self.noise_deg = p.noise_db, p.noise_deg
        self.fit_phase = p.fit_phase
        self.iterations = p.iterations
        self.dispersion, self.rational_start, self.restarts = p.dispersion, p.rational_start, p.restarts
        self.jacobian_units = p.jacobian_units
        self.device = torch.device(device)

    def setup(self, env_info: EnvInfo, seed: int) -> None:
        from tunekit.filters.diagnose import require_coupling_model, screw_jacobian, target_rows
        from tunekit.filters.extraction import NoiseModel, Topology

        super().setup(env_info, seed)
        if env_info.filter_model is None:
            raise TunekitError("model-tuner needs the recipe's filter model (its design and screw model); "
                               "this environment gives none")
        model = require_coupling_model(env_info.filter_model, "model-tuner")
        if model.num_screws != env_info.num_screws:
            raise TunekitError(f"model-tuner: the filter model has {model.num_screws} screws, the environment "
                               f"{env_info.num_screws}")
        self.model = model
        self.device = torch.device(env_info.device)
        dev = self.device
        self._design = torch.as_tensor(model.design, dtype=torch.float64, device=dev)
        self._topology = Topology.of_design(model.design)
        self._jacobian0 = screw_jacobian(model, self.jacobian_units).to(dev)  # (m, K, K)
        targets = target_rows(model)
        self._rows = torch.tensor([i for i, _ in targets], device=dev)
        self._cols = torch.tensor([j for _, j in targets], device=dev)
        self._noise = NoiseModel(self.noise_db, self.noise_deg)
        self._frequencies = model.frequencies_mhz.detach().to(dev, torch.float64)
        self._passband = (model.plan.f1_mhz, model.plan.f2_mhz)
        q = getattr(model, "values", {}).get("q_unloaded", float("inf"))
        self._q = float(sum(q) / len(q)) if isinstance(q, list | tuple) else float(q)  # one Qu per resonator: the start's mean
        self._allocate(env_info.num_envs)

    def _allocate(self, n: int) -> None:
        m, size = self.env_info.num_screws, self._design.shape[0]
        self._fresh = torch.ones(n, dtype=torch.bool, device=self.device)
        self._matrix = self._design.expand(n, size, size).clone()
        self._moves = torch.zeros(n, m, dtype=torch.float64, device=self.device)  # screw moves since the start at the last measurement
        j = self._jacobian0[:, self._rows, self._cols].T  # (T, m)
        self._j = j.expand(n, -1, -1).clone()

    def reset(self, env_ids: torch.Tensor) -> None:
        env_ids = env_ids.to(self.device)
        if env_ids.numel() and int(env_ids.max()) >= self._fresh.numel():
            self._allocate(int(env_ids.max()) + 1)
        self._fresh[env_ids] = True
        self._moves[env_ids] = 0.0
        self._matrix[env_ids] = self._design
        self._j[env_ids] = self._jacobian0[:, self._rows, self._cols].T

    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        from tunekit.filters.extraction import extract

        if "s21" not in observations.keys():
            raise TunekitError("model-tuner needs S21 (a 2-port sweep); this filter model or bench measures S11 only")
        n = observations["s11"].shape[0]
        if n != self._fresh.numel():
            self._allocate(n)
        moves = observations["screw_moves"].to(self.device, torch.float64)
        made = torch.where(self._fresh[:, None], torch.zeros_like(moves), moves - self._moves)  # (n, m)
        # warm start: the last extraction plus the predicted effect of the move made since
        predicted = self._matrix + torch.einsum("nm,mij->nij", made, self._jacobian0)
        start = torch.where(self._fresh[:, None, None], self._design.expand_as(predicted), predicted)
        curve = lambda name: torch.view_as_complex(observations[name].to(self.device, torch.float64).contiguous())  # noqa: E731
        s22 = curve("s22") if "s22" in observations.keys() else None
        s11, s21 = curve("s11"), curve("s21")
        common = dict(passband_mhz=self._passband, design=self.model.design, q_unloaded=self._q,
                      topology=self._topology, fit_phase=self.fit_phase, noise=self._noise,
                      iterations=self.iterations, seed=int(self.seed), dispersion=self.dispersion)
        fit = extract(self._frequencies, s11, s21, s22, start=start, restarts=self.restarts, **common)
        lost = (~fit.reliable).nonzero().flatten()
        if self.rational_start and lost.numel() > 0:
            from tunekit.filters.extraction import keep_better
            from tunekit.filters.rational import rational_start

            pick = lambda z: None if z is None else z[lost]  # noqa: E731
            rs = rational_start(self._frequencies, s11[lost], s21[lost], pick(s22), passband_mhz=self._passband,
                                topology=self._topology)
            again = extract(self._frequencies, s11[lost], s21[lost], pick(s22), start=rs.matrix,
                            start_phase=rs.phase, start_loss=rs.loss, **{**common, "restarts": 0})
            fit, _ = keep_better(fit, lost, again)
        extracted = fit.matrix  # (n, K, K)
        rows, cols = self._rows, self._cols
        if self.broyden:
            change = extracted[:, rows, cols] - self._matrix[:, rows, cols]  # (n, T)
            norm = (made * made).sum(dim=1)
            update = (~self._fresh) & fit.reliable & (norm > 1e-12)
            miss = change - (self._j @ made[..., None])[..., 0]
            rank_one = miss[:, :, None] * made[:, None, :] / norm.clamp_min(1e-12)[:, None, None]
            self._j = torch.where(update[:, None, None], self._j + rank_one, self._j)
        gap = self._design[rows, cols][None] - extracted[:, rows, cols]  # (n, T)
        dz = torch.linalg.lstsq(self._j, gap[..., None]).solution[..., 0] * self.gain
        self._matrix = extracted
        self._moves = moves
        self._fresh[:] = False
        action = (dz / self.env_info.step_size).clamp(-1.0, 1.0)
        low, high = self.env_info.action_low.to(self.device).double(), self.env_info.action_high.to(self.device).double()
        action = torch.maximum(torch.minimum(action, high), low)
        return action.to(torch.float32)
