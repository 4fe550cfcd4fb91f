"""The inverse model g: a measured curve -> the old (trained) unit's screw positions.

Fitted on the (screw positions -> sweep) pairs recorded while the policy trained (the data-set
format, ``tunekit.data.dataset``). Its inputs default to the complex S11 (real and imaginary part
at every sweep point), not |S11| in dB: for a lossless, mirror-symmetric design |S11| = |S22|, so a
state and its mirror image (resonator k <-> N+1-k) give the same dB curve and a dB-only model can
only predict their average; the phase tells them apart. The inputs are standardised per point,
compressed to ``components`` principal directions, and fed to an MLP whose outputs are the screw
positions scaled to [-1, 1] by the screw limits; training is Adam on the mean squared error with a
held-out split and early stopping (the best validation epoch is kept).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import torch
from torch import nn

from tunekit.agents.networks import mlp
from tunekit.errors import TunekitError
from tunekit.settings import InverseSettings
from tunekit.filters.base import Sweep, db

FORMAT = "tunekit-inverse-model"


def curve_inputs(s11: torch.Tensor, s21: torch.Tensor | None, inputs: str) -> torch.Tensor:
    """``(n, D)`` float32 model inputs from ``(n, P)`` complex sweeps.

    ``s11``: ``[Re S11, Im S11]`` (D = 2P); ``s11-db``: ``|S11| dB / 20`` (D = P);
    ``s11-s21``: ``[Re S11, Im S11, Re S21, Im S21]`` (D = 4P).
    """
    if inputs == "s11-db":
        return (db(s11) / 20.0).to(torch.float32)
    parts = [s11.real, s11.imag]
    if inputs == "s11-s21":
        if s21 is None:
            raise TunekitError("transfer.inverse.inputs = 's11-s21' needs S21, but these sweeps carry none; use 's11'")
        parts += [s21.real, s21.imag]
    return torch.cat(parts, dim=1).to(torch.float32)


def sweep_inputs(sweep: Sweep, inputs: str) -> torch.Tensor:
    return curve_inputs(sweep.s11, sweep.s21, inputs)


class InverseModel:
    """g: curve inputs ``(n, D)`` -> screw positions ``(n, m)`` of the unit it was fitted on.

    Args:
        num_screws: m.
        num_points: P, points of the sweep.
        screw_low: ``(m,)`` lower screw limits of the old unit.
        screw_high: ``(m,)`` upper limits.
        settings: architecture and training settings (``[transfer.inverse]``).
        device: torch device.
    """

    def __init__(self, num_screws: int, num_points: int, screw_low, screw_high,
                 settings: InverseSettings | None = None, device: str | torch.device = "cpu"):
        self.settings = settings or InverseSettings()
        self.num_screws, self.num_points = int(num_screws), int(num_points)
        self.device = torch.device(device)
        self.screw_low = torch.as_tensor(screw_low, dtype=torch.float32, device=self.device)
        self.screw_high = torch.as_tensor(screw_high, dtype=torch.float32, device=self.device)
        per_point = {"s11": 2, "s11-db": 1, "s11-s21": 4}[self.settings.inputs]
        self.input_dim = per_point * self.num_points
        self.mean = torch.zeros(self.input_dim, device=self.device)
        self.std = torch.ones(self.input_dim, device=self.device)
        self.projection: torch.Tensor | None = None  # (D, c) principal directions
        width = self.input_dim if self.settings.components is None else min(self.settings.components, self.input_dim)
        self.net: nn.Module = mlp(width, self.settings.hidden, self.num_screws, "silu").to(self.device)
        self.report: dict[str, Any] = {}

    @property
    def inputs(self) -> str:
        return self.settings.inputs

    # -- prediction ----------------------------------------------------------------------------
    def _features(self, x: torch.Tensor) -> torch.Tensor:
        x = (x.to(self.device, torch.float32) - self.mean) / self.std
        return x @ self.projection if self.projection is not None else x

    def _to_screws(self, u: torch.Tensor) -> torch.Tensor:
        return 0.5 * (self.screw_low + self.screw_high) + 0.5 * (self.screw_high - self.screw_low) * u

    def _to_unit(self, z: torch.Tensor) -> torch.Tensor:
        return (z - 0.5 * (self.screw_low + self.screw_high)) / (0.5 * (self.screw_high - self.screw_low))

    @torch.no_grad()
    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """``(n, m)`` old-unit screw positions for ``(n, D)`` curve inputs (``curve_inputs``)."""
        if x.shape[-1] != self.input_dim:
            raise TunekitError(f"inverse model: inputs have {x.shape[-1]} values per curve, the model reads {self.input_dim} "
                               f"({self.inputs} on {self.num_points} points)")
        self.net.eval()
        return self._to_screws(self.net(self._features(x)))

    def predict_sweep(self, sweep: Sweep) -> torch.Tensor:
        return self.predict(sweep_inputs(sweep, self.inputs))

    # -- fitting -------------------------------------------------------------------------------
    def fit(self, inputs: torch.Tensor, screws: torch.Tensor, seed: int = 0) -> dict[str, Any]:
        """Fit on ``(N, D)`` curve inputs and the ``(N, m)`` screw positions they were measured at.

        Returns:
            The report (also kept as ``self.report``): ``train_pairs``, ``validation_pairs``,
            ``epochs``, ``seconds``, and on the held-out pairs ``validation_rmse`` (screw units, over
            all screws), ``validation_rmse_per_screw``, ``validation_p95_abs``,
            ``validation_max_abs``, ``validation_rmse_fraction_of_range``.
        """
        s = self.settings
        started = time.monotonic()
        x = inputs.to(self.device, torch.float32)
        z = screws.to(self.device, torch.float32)
        n = x.shape[0]
        generator = torch.Generator(device="cpu").manual_seed(seed)
        order = torch.randperm(n, generator=generator).to(self.device)
        if s.max_pairs is not None and n > s.max_pairs:
            order, n = order[: s.max_pairs], s.max_pairs
        n_val = max(1, int(round(n * s.validation_fraction)))
        if n - n_val < 2:
            raise TunekitError(f"inverse model: {n} pairs are too few to fit and validate; record more pairs")
        val, train = order[:n_val], order[n_val:]
        self.mean = x[train].mean(dim=0)
        self.std = x[train].std(dim=0).clamp_min(1e-6)
        if s.components is not None:
            standard = (x[train] - self.mean) / self.std
            _, _, vh = torch.linalg.svd(standard[: min(len(train), 20_000)].double(), full_matrices=False)
            self.projection = vh[: min(s.components, vh.shape[0])].T.float().contiguous()
            if self.projection.shape[1] != self.net[0].in_features:  # fewer pairs than components
                with torch.random.fork_rng(devices=[]):
                    torch.manual_seed(seed)
                    self.net = mlp(self.projection.shape[1], s.hidden, self.num_screws, "silu").to(self.device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for layer in self.net.modules():
                if isinstance(layer, nn.Linear):
                    layer.reset_parameters()
        features = self._features(x)
        targets = self._to_unit(z)
        optimizer = torch.optim.Adam(self.net.parameters(), lr=s.lr)
        best, best_state, since, epochs = math.inf, None, 0, 0
        for epoch in range(s.epochs):
            self.net.train()
            perm = train[torch.randperm(len(train), generator=generator).to(self.device)]
            for batch in perm.split(s.batch_size):
                loss = (self.net(features[batch]) - targets[batch]).pow(2).mean()
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
            epochs = epoch + 1
            with torch.no_grad():
                self.net.eval()
                val_loss = float((self.net(features[val]) - targets[val]).pow(2).mean())
            if val_loss < best - 1e-7:
                best, since = val_loss, 0
                best_state = {k: v.clone() for k, v in self.net.state_dict().items()}
            else:
                since += 1
                if since >= s.patience:
                    break
        if best_state is not None:
            self.net.load_state_dict(best_state)
        self.report = {
            "inputs": s.inputs,
            "train_pairs": int(len(train)),
            "validation_pairs": int(n_val),
            "epochs": epochs,
            "seconds": round(time.monotonic() - started, 3),
            **self.errors(x[val], z[val], "validation"),
        }
        return self.report

    @torch.no_grad()
    def errors(self, inputs: torch.Tensor, screws: torch.Tensor, prefix: str) -> dict[str, Any]:
        """Prediction errors on ``(n, D)`` inputs with known ``(n, m)`` screws, screw units."""
        error = self.predict(inputs) - screws.to(self.device, torch.float32)
        width = (self.screw_high - self.screw_low).mean()
        rmse = float(error.pow(2).mean().sqrt())
        return {
            f"{prefix}_rmse": rmse,
            f"{prefix}_rmse_per_screw": error.pow(2).mean(dim=0).sqrt().tolist(),
            f"{prefix}_p95_abs": float(torch.quantile(error.abs().flatten(), 0.95)),
            f"{prefix}_max_abs": float(error.abs().max()),
            f"{prefix}_rmse_fraction_of_range": rmse / float(width),
        }

    # -- saving --------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "settings": self.settings.model_dump(),
            "num_screws": self.num_screws,
            "num_points": self.num_points,
            "screw_low": self.screw_low.cpu(),
            "screw_high": self.screw_high.cpu(),
            "mean": self.mean.cpu(),
            "std": self.std.cpu(),
            "projection": None if self.projection is None else self.projection.cpu(),
            "net": {k: v.cpu() for k, v in self.net.state_dict().items()},
            "report": self.report,
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any], device: str | torch.device = "cpu",
                        where: str = "inverse model") -> "InverseModel":
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise TunekitError(f"{where} is not a tunekit inverse model (inverse_model.pt of a transfer run)")
        settings = InverseSettings(**state["settings"])
        model = cls(state["num_screws"], state["num_points"], state["screw_low"], state["screw_high"], settings, device)
        model.mean, model.std = state["mean"].to(model.device), state["std"].to(model.device)
        if state["projection"] is not None:
            model.projection = state["projection"].to(model.device)
            model.net = mlp(model.projection.shape[1], settings.hidden, model.num_screws, "silu").to(model.device)
        model.net.load_state_dict(state["net"])
        model.report = dict(state.get("report", {}))
        return model


def dataset_tensors(data, inputs: str, device: str | torch.device = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """``(inputs (N, D), screws (N, m))`` of a ``tunekit.data.dataset.Dataset``."""
    s11 = torch.from_numpy(np.ascontiguousarray(data.s11))
    s21 = None if data.s21 is None else torch.from_numpy(np.ascontiguousarray(data.s21))
    x = curve_inputs(s11, s21, inputs).to(device)
    return x, torch.from_numpy(data.screws).to(device, torch.float32)
