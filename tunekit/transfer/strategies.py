"""Transfer strategies: the mapping h from old-unit screw positions to new-unit ones.

A strategy is fitted on k pairs ``(x_i, z_i)``: ``z_i`` a random placement of the new unit's screws
and ``x_i = g(S11 measured there)`` its old-equivalent position predicted by the inverse model. In
the transferring phase it turns a move the old policy proposes in old-unit coordinates into a move
of the new unit's screws (``move``). Registered in the ``transfer`` registry; the recipe's
``[transfer] kind = ...`` picks one, its other keys (besides the procedure's settings) are the
constructor's parameters.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import torch

from tunekit.agents.networks import mlp
from tunekit.errors import TunekitError
from tunekit.registry import validate_params
from tunekit.transfer.params import LinearMappingParams, MLPMappingParams, NoTransferParams


class MappingError(TunekitError):
    """A mapping that cannot be fitted from the pairs given (singular or ill-conditioned)."""


class TransferStrategy(ABC):
    """Maps old-unit screw positions to new-unit ones.

    ``needs_pairs`` false means the strategy uses no measurements of the new unit (and no inverse
    model): ``fit`` is not called.
    """

    needs_pairs: bool = True

    def fit(self, old: torch.Tensor, new: torch.Tensor, seed: int = 0) -> dict[str, Any]:
        """Fit on ``(k, m)`` old-equivalent positions and the ``(k, m)`` new-unit placements.

        Returns:
            A report for ``summary.json`` (residuals, condition numbers).
        """
        return {}

    @abstractmethod
    def to_new(self, old: torch.Tensor) -> torch.Tensor:
        """``(n, m)`` new-unit positions ``h(x)`` of ``(n, m)`` old-unit positions ``x``."""

    def move(self, old: torch.Tensor, old_move: torch.Tensor) -> torch.Tensor:
        """``(n, m)`` new-unit move ``h(x + dx) - h(x)`` for a move ``dx`` proposed at old position ``x``."""
        return self.to_new(old + old_move) - self.to_new(old)

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


class NoTransfer(TransferStrategy):
    """The old policy as is: its moves run unchanged on the new unit (h = identity), the honest lower bound."""

    needs_pairs = False
    Params = NoTransferParams

    def __init__(self, **params: Any):
        validate_params(NoTransferParams, params, "transfer")

    def to_new(self, old: torch.Tensor) -> torch.Tensor:
        return old

    def move(self, old: torch.Tensor, old_move: torch.Tensor) -> torch.Tensor:
        return old_move


def condition_number(matrix: torch.Tensor) -> float:
    """2-norm condition number, inf for a singular matrix."""
    s = torch.linalg.svdvals(matrix.to(torch.float64))
    return math.inf if float(s[-1]) <= 0.0 else float(s[0] / s[-1])


class LinearMapping(TransferStrategy):
    """Affine least squares between old-equivalent and new screw positions.

    The fit runs in the well-posed direction: the new placements ``z`` are exact (the robot set
    them) and the old-equivalent ``x = g(S11)`` carry the inverse model's error, so ordinary least
    squares of ``x`` on ``[z, 1]`` is unbiased, ``x = A z + b``; the mapping is its inverse
    ``h(x) = A^-1 (x - b)`` and a move ``dx`` becomes ``A^-1 dx``. Both steps are checked: the
    placements' design matrix ``[z, 1]`` (columns scaled to unit norm), singular when k < m + 1 or
    when a screw hardly varied, and ``A``, singular when the old-equivalent positions do not follow
    some new screw. Either condition number above ``max_condition`` is an error naming it.
    """

    Params = LinearMappingParams

    def __init__(self, **params: Any):
        max_condition = validate_params(LinearMappingParams, params, "transfer").max_condition
        if not max_condition > 1:
            raise TunekitError(f"transfer.max_condition = {max_condition}: must be > 1")
        self.max_condition = float(max_condition)
        self.A: torch.Tensor | None = None  # (m, m), x = A z + b
        self.b: torch.Tensor | None = None  # (m,)
        self.A_inv: torch.Tensor | None = None

    def fit(self, old: torch.Tensor, new: torch.Tensor, seed: int = 0) -> dict[str, Any]:
        x, z = old.to(torch.float64), new.to(torch.float64)
        k, m = z.shape
        if k < m + 1:
            raise MappingError(
                f"transfer (linear): {k} placements cannot fix an affine map of {m} screws, which has {m + 1} "
                f"unknowns per screw; the design matrix is singular (condition number inf). Use pairs >= {m + 1}"
            )
        design = torch.cat([z, torch.ones(k, 1, dtype=z.dtype, device=z.device)], dim=1)
        scaled = design / design.norm(dim=0).clamp_min(1e-300)
        design_condition = condition_number(scaled)
        if not design_condition <= self.max_condition:
            spread = z.std(dim=0)
            flat = int(spread.argmin())
            raise MappingError(
                f"transfer (linear): the {k} placements make an ill-conditioned least-squares problem (condition "
                f"number {design_condition:.3g} > max_condition {self.max_condition:.3g}); screw {flat} varies least "
                f"(std {float(spread[flat]):.3g}). Place the screws over their whole range, or use more pairs"
            )
        solution = torch.linalg.lstsq(design, x).solution  # (m + 1, m)
        A, b = solution[:m].T.contiguous(), solution[m]
        map_condition = condition_number(A)
        if not map_condition <= self.max_condition:
            raise MappingError(
                f"transfer (linear): the fitted map old = A new + b is singular or ill-conditioned (condition number "
                f"of A {map_condition:.3g} > max_condition {self.max_condition:.3g}): the old-equivalent positions "
                "hardly follow some new screw, so moves cannot be mapped back. Check the inverse model's validation "
                "error and that the new unit has the old one's screws"
            )
        self.A, self.b, self.A_inv = A, b, torch.linalg.inv(A)
        residual = x - z @ A.T - b
        return {
            "design_condition": design_condition,
            "map_condition": map_condition,
            "A": A.tolist(),
            "b": b.tolist(),
            "residual_rmse": float(residual.pow(2).mean().sqrt()),
        }

    def _check(self) -> None:
        if self.A_inv is None:
            raise TunekitError("transfer (linear): the mapping is not fitted; call fit() first")

    def to_new(self, old: torch.Tensor) -> torch.Tensor:
        self._check()
        A_inv, b = self.A_inv.to(old.device), self.b.to(old.device)
        return ((old.to(torch.float64) - b) @ A_inv.T).to(old.dtype)

    def move(self, old: torch.Tensor, old_move: torch.Tensor) -> torch.Tensor:
        self._check()
        return (old_move.to(torch.float64) @ self.A_inv.to(old_move.device).T).to(old_move.dtype)

    def state_dict(self) -> dict[str, Any]:
        return {"A": self.A, "b": self.b}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.A, self.b = state["A"].to(torch.float64), state["b"].to(torch.float64)
        self.A_inv = torch.linalg.inv(self.A)


class MLPMapping(TransferStrategy):
    """A small MLP h: old -> new positions, on top of the affine fit: ``h(x) = h_lin(x) + r(x)``.

    The affine part is ``LinearMapping``'s (with its checks); the residual network ``r`` starts at
    zero and is trained full-batch on the pairs (Adam, weight decay, inputs and outputs scaled by
    the screw ranges), stopped early on a held-out share, so on a unit that is affine it stays
    close to the linear map and elsewhere it learns the bend. A move is ``h(x + dx) - h(x)``.
    """

    Params = MLPMappingParams

    def __init__(self, **params: Any):
        p = validate_params(MLPMappingParams, params, "transfer")
        hidden, epochs, lr, weight_decay = p.hidden, p.epochs, p.lr, p.weight_decay
        validation_fraction, patience, max_condition = p.validation_fraction, p.patience, p.max_condition
        if not 0 < validation_fraction < 1:
            raise TunekitError(f"transfer.validation_fraction = {validation_fraction}: must lie in (0, 1)")
        self.hidden, self.epochs, self.lr = list(hidden), int(epochs), float(lr)
        self.weight_decay, self.validation_fraction, self.patience = float(weight_decay), float(validation_fraction), int(patience)
        self.linear = LinearMapping(max_condition=max_condition)
        self.net: torch.nn.Module | None = None
        self.scale: torch.Tensor | None = None  # (m,) typical screw spread, for unit-free training
        self.centre: torch.Tensor | None = None

    def fit(self, old: torch.Tensor, new: torch.Tensor, seed: int = 0) -> dict[str, Any]:
        report = {"linear": self.linear.fit(old, new)}
        x, z = old.to(torch.float32), new.to(torch.float32)
        k, m = x.shape
        self.centre, self.scale = x.mean(dim=0), x.std(dim=0).clamp_min(1e-6)
        out_scale = z.std(dim=0).clamp_min(1e-6)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.net = mlp(m, self.hidden, m, "silu").to(x.device)
            torch.nn.init.zeros_(self.net[-1].weight)
            torch.nn.init.zeros_(self.net[-1].bias)
        self.out_scale = out_scale
        generator = torch.Generator(device="cpu").manual_seed(seed)
        order = torch.randperm(k, generator=generator).to(x.device)
        n_val = max(2, int(round(k * self.validation_fraction))) if k >= 10 else 0
        val, train = order[:n_val], order[n_val:]
        base = self.linear.to_new(x).to(torch.float32)
        target = (z - base) / out_scale
        inputs = (x - self.centre) / self.scale
        optimizer = torch.optim.AdamW(self.net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        best, best_state, since, steps = math.inf, None, 0, 0
        for step in range(self.epochs):
            self.net.train()
            loss = (self.net(inputs[train]) - target[train]).pow(2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            steps = step + 1
            if n_val:
                with torch.no_grad():
                    held = float((self.net(inputs[val]) - target[val]).pow(2).mean())
                if held < best - 1e-9:
                    best, since = held, 0
                    best_state = {key: v.clone() for key, v in self.net.state_dict().items()}
                else:
                    since += 1
                    if since >= self.patience:
                        break
        if best_state is not None:
            self.net.load_state_dict(best_state)
        self.net.eval()
        with torch.no_grad():
            residual = self.to_new(x) - z
            linear_residual = base - z
        report.update({
            "steps": steps,
            "validation_pairs": int(n_val),
            "residual_rmse_new": float(residual.pow(2).mean().sqrt()),
            "linear_residual_rmse_new": float(linear_residual.pow(2).mean().sqrt()),
        })
        if n_val:
            report["validation_rmse_new"] = float(residual[val].pow(2).mean().sqrt())
            report["linear_validation_rmse_new"] = float(linear_residual[val].pow(2).mean().sqrt())
        return report

    @torch.no_grad()
    def to_new(self, old: torch.Tensor) -> torch.Tensor:
        if self.net is None:
            raise TunekitError("transfer (mlp): the mapping is not fitted; call fit() first")
        x = old.to(torch.float32)
        r = self.net((x - self.centre.to(x.device)) / self.scale.to(x.device)) * self.out_scale.to(x.device)
        return (self.linear.to_new(x).to(torch.float32) + r).to(old.dtype)

    def state_dict(self) -> dict[str, Any]:
        return {"linear": self.linear.state_dict(), "net": None if self.net is None else self.net.state_dict(),
                "centre": self.centre, "scale": self.scale, "out_scale": self.out_scale, "hidden": self.hidden}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.linear.load_state_dict(state["linear"])
        self.centre, self.scale, self.out_scale = state["centre"], state["scale"], state["out_scale"]
        m = self.centre.numel()
        self.net = mlp(m, state["hidden"], m, "silu")
        self.net.load_state_dict(state["net"])
        self.net.eval()
