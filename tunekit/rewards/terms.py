"""The paper's goal, limit and Euclidean-distance terms, plus potential-based return-loss shaping."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from tunekit.errors import TunekitError
from tunekit.filters.response import small_batch_numpy
from tunekit.registry import validate_params
from tunekit.rewards.base import RewardTerm, Transition
from tunekit.rewards.params import DistanceParams, GoalParams, LimitParams, ReturnLossShapingParams


_NUMPY_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}


class Goal(RewardTerm):
    """``target`` on the move that meets the spec, ``penalty`` on every other move (the paper's r_goal)."""

    Params = GoalParams

    def __init__(self, **params: Any):
        p = validate_params(GoalParams, params, self.key)
        self.target = p.target
        self.penalty = p.penalty

    def __call__(self, transition: Transition) -> torch.Tensor:
        s = transition.success
        dtype = transition.screws_after.dtype
        if small_batch_numpy(s.shape[0], s.device):  # the same values: where picks one of two constants
            target, penalty = self._constants(dtype)
            return torch.from_numpy(np.where(s.numpy(), target, penalty))
        return torch.where(s, self.target, self.penalty).to(dtype)

    def _constants(self, dtype: torch.dtype) -> np.ndarray:
        """``target`` and ``penalty`` as ``torch.where`` gives them (the default dtype), then in ``dtype``."""
        cache = self.__dict__.setdefault("_constants_cache", {})
        key = (dtype, torch.get_default_dtype(), self.target, self.penalty)
        if key not in cache:
            cache[key] = torch.tensor([self.target, self.penalty], dtype=key[1]).to(dtype).numpy()
        return cache[key]


class Limit(RewardTerm):
    """``penalty / m`` for each of the m screws whose move was refused at its range limit (the paper's r_limit).

    With all screws at a limit the term gives ``penalty`` in total.
    """

    Params = LimitParams

    def __init__(self, **params: Any):
        p = validate_params(LimitParams, params, self.key)
        self.penalty = p.penalty

    def __call__(self, transition: Transition) -> torch.Tensor:
        hits = transition.limit_hits
        dtype = transition.screws_after.dtype
        if small_batch_numpy(hits.shape[0], hits.device) and dtype in (torch.float32, torch.float64):
            # torch's CPU mean is the sum over the count: here an exact count of hits, divided alike
            counts = hits.numpy().sum(axis=1).astype(_NUMPY_DTYPES[dtype])
            return torch.from_numpy(counts / counts.dtype.type(hits.shape[1]) * self.penalty)
        return hits.to(dtype).mean(dim=1) * self.penalty


class Distance(RewardTerm):
    """The paper's Euclidean baseline: ``improved`` when the distance to the spec line shrank, else ``otherwise``.

    ``delta = sqrt(sum over passband points with S11 above the line of (S11_dB + RL)^2)``, with RL
    the spec's return loss; a tuned curve has delta 0, and a move that keeps it at 0 is not an
    improvement.
    """

    Params = DistanceParams

    def __init__(self, **params: Any):
        p = validate_params(DistanceParams, params, self.key)
        self.improved = p.improved
        self.otherwise = p.otherwise

    @staticmethod
    def delta(s11_db: torch.Tensor, passband_index: torch.Tensor, return_loss_db: float) -> torch.Tensor:
        """``(n,)`` the paper's delta_t from ``(n, P)`` S11 dB."""
        excess = (s11_db.index_select(1, passband_index) + return_loss_db).clamp_min(0.0)
        return excess.square().sum(dim=1).sqrt()

    def __call__(self, transition: Transition) -> torch.Tensor:
        rl, index = transition.spec.return_loss_db, transition.passband_index
        before = self.delta(transition.before.s11_db(), index, rl)
        after = self.delta(transition.after.s11_db(), index, rl)
        return torch.where(after < before, self.improved, self.otherwise).to(before.dtype)


class ReturnLossShaping(RewardTerm):
    """Potential-based shaping on the worst in-band return loss: ``gamma * phi(s') - phi(s)``.

    ``phi(s) = -max(0, RL - worst_return_loss_db(s)) / scale_db``: how many dB the worst in-band
    point still misses the spec, negative, 0 once the return loss is met. Shaping of this form
    (Ng, Harada & Russell 1999) leaves the optimal policy unchanged when ``gamma`` is the agent's
    discount; the potential of the terminal (spec met) state is 0, which the form gives by itself.
    A time-out is no terminal state: there ``phi(s')`` is the real next state's potential.
    """

    Params = ReturnLossShapingParams

    def __init__(self, **params: Any):
        p = validate_params(ReturnLossShapingParams, params, self.key)
        gamma, scale_db = p.gamma, p.scale_db
        if not 0.0 <= gamma <= 1.0:
            raise TunekitError(f"{self.key}.gamma = {gamma}: must lie in [0, 1]")
        if scale_db is not None and scale_db <= 0:
            raise TunekitError(f"{self.key}.scale_db = {scale_db}: must be > 0 dB")
        self.gamma = gamma
        self.scale_db = scale_db

    def potential(self, worst_return_loss_db: torch.Tensor, return_loss_db: float) -> torch.Tensor:
        scale = self.scale_db if self.scale_db is not None else return_loss_db
        return -(return_loss_db - worst_return_loss_db).clamp_min(0.0) / scale

    def __call__(self, transition: Transition) -> torch.Tensor:
        rl = transition.spec.return_loss_db
        phi_before = self.potential(transition.worst_return_loss_before_db, rl)
        phi_after = self.potential(transition.worst_return_loss_after_db, rl)
        phi_after = torch.where(transition.success, torch.zeros_like(phi_after), phi_after)
        return self.gamma * phi_after - phi_before
