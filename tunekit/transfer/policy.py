"""The transferring phase: the old policy, the inverse model and a mapping, acting on the new unit.

One step on the new unit (paper Fig. 5b), for every env of a batch at once:

1. measure the new unit: sweep ``S`` at its current (unknown to the policy) screws ``z``;
2. the old policy reads its usual features of ``S`` and proposes actions ``a`` in [-1, 1]^m, i.e.
   the old-unit move ``dx = a * step_size_old``;
3. the inverse model gives the old-equivalent position ``x = g(S)``; a screw whose old move would
   leave the old unit's range (or go further out, for a new unit whose range maps beyond it) is
   held (``dx_k = 0``), as the old environment would have held it;
4. the mapping turns the target old position into new-unit positions and the difference is
   executed: ``dz = h(x + dx) - h(x)`` (for the linear map exactly ``A^-1 dx``);
5. the new unit's environment moves ``z <- z + dz`` (a screw that would leave the new range stays
   put), and the loop repeats from 1 until the spec holds or the step limit.

Anchoring the move at ``h(x)`` rather than at the true ``z`` means that neither the robot's absolute
screw positions (which the policy never sees) nor a constant error of ``g`` or ``h`` enter the move:
to first order only the mapping's Jacobian does. With ``h`` = identity (strategy ``none``) the
move is the old policy's own, unchanged, and no inverse model is needed.

The new unit is stepped by an ordinary ``TuningEnv`` through the shared evaluation protocol: its
observation group ``policy`` carries the old observation's features followed by the inverse model's
inputs (``TransferObservation``), and ``TransferredPolicy`` emits ``dz / move_scale`` as actions of
an env whose ``step_size`` is ``move_scale`` (``max_move``, by default wide enough that no mapped
move is clipped; a clipped move is counted as an invalid action by the env).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from tunekit.agents.base import Agent
from tunekit.filters.base import FilterModel, Sweep
from tunekit.observations.base import Observation
from tunekit.transfer.inverse import InverseModel, sweep_inputs
from tunekit.transfer.strategies import TransferStrategy


class TransferObservation(Observation):
    """The old observation's features, then (with an inverse model) the inverse model's inputs.

    Args:
        source: the old policy's observation, with its stored fit loaded.
        inverse: the inverse model whose inputs are appended, or None.
    """

    def __init__(self, source: Observation, inverse: InverseModel | None):
        self.source, self.inverse = source, inverse
        self.key = getattr(source, "key", "observation")
        self.reads_phase = bool(getattr(source, "reads_phase", False))

    def setup(self, filter_model: FilterModel, units: TensorDict, generator: torch.Generator) -> None:
        self.source.setup(filter_model, units, generator)
        self.source_dim = self.source.dim
        self.dim = self.source_dim + (self.inverse.input_dim if self.inverse is not None else 0)

    def __call__(self, sweep: Sweep, screw_moves: torch.Tensor) -> torch.Tensor:
        features = self.source(sweep, screw_moves)
        if self.inverse is None:
            return features
        return torch.cat([features.to(torch.float32), sweep_inputs(sweep, self.inverse.inputs).to(features.device)], dim=1)

    def state_dict(self) -> dict[str, Any]:
        return self.source.state_dict()


class TransferredPolicy:
    """The old agent acting on the new unit through the inverse model and a mapping (module docstring).

    Args:
        agent: the trained agent (old unit).
        strategy: the fitted mapping.
        observation: the new unit's env observation; its first ``source_dim`` features are the old
            observation's, the rest the inverse model's inputs.
        step_size: the old environment's step size (screw move at action 1.0), old-unit units.
        old_low: ``(m,)`` the old unit's lower screw limits.
        old_high: ``(m,)`` upper limits.
        move_scale: the new unit's env ``step_size``; actions are ``dz / move_scale``.
    """

    def __init__(self, agent: Agent, strategy: TransferStrategy, observation: TransferObservation,
                 step_size: float, old_low: torch.Tensor, old_high: torch.Tensor, move_scale: float):
        self.agent, self.strategy, self.observation = agent, strategy, observation
        self.inverse = observation.inverse
        self.step_size, self.move_scale = float(step_size), float(move_scale)
        self.old_low, self.old_high = old_low, old_high

    def reset(self, env_ids: torch.Tensor) -> None:
        self.agent.reset(env_ids)

    @torch.no_grad()
    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        """``(n, m)`` actions of the new unit's env: ``dz / move_scale``."""
        x = observations["policy"]
        split = self.observation.source_dim
        old_obs = observations.clone(recurse=False)
        old_obs["policy"] = x[:, :split]
        a = self.agent.act(old_obs, explore=False)
        old_move = a.to(torch.float32) * self.step_size
        if self.inverse is None:
            new_move = self.strategy.move(torch.zeros_like(old_move), old_move)
        else:
            old = self.inverse.predict(x[:, split:]).to(old_move.device)
            low, high = self.old_low.to(old.device, old.dtype), self.old_high.to(old.device, old.dtype)
            target = old + old_move
            # Hold only a move that leaves the range or goes further out: a new unit can sit where
            # the old one never was (its range maps beyond the old one), and must be let back in.
            leaving = ((target < low) & (old_move < 0)) | ((target > high) & (old_move > 0))
            old_move = torch.where(leaving, torch.zeros_like(old_move), old_move)
            new_move = self.strategy.move(old, old_move)
        return new_move / self.move_scale
