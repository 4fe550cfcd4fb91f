"""What every observation is: a sweep (plus the robot's own screw moves) in, a feature row out."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any

import torch

from tunekit.filters.base import FilterModel, Sweep

if TYPE_CHECKING:
    from tensordict import TensorDict


class Observation(ABC):
    """Turns what the bench can measure into the feature vector a policy reads.

    Life cycle: the environment calls ``setup`` once (a fitted observation such as PCA fits there,
    unless ``load_state_dict`` gave it a stored fit), then calls the observation once per step with
    the batched sweep. ``dim`` is valid after ``setup``.

    Only what a real bench knows may enter: the measured sweep, and the screw moves the robot made
    since the episode start (``screw_moves``); never absolute screw positions or the unit's
    parameters.
    """

    dim: int
    key: str = "observation"  # recipe path, used in error messages
    # True when the features change with the fixture's port phase loading and cable delay (they
    # read the phase of the sweep as measured; |S| does not change): such a policy needs a VNA
    # calibrated at the filter's ports, or training with the bench's phase loading.
    reads_phase: bool = False

    def setup(self, filter_model: FilterModel, units: TensorDict, generator: torch.Generator) -> None:
        """Prepare for ``filter_model``'s sweeps (resolve windows, fit if needed).

        Args:
            filter_model: the model whose sweeps will be observed.
            units: ``(n,)`` units that training will see, for observations that fit on sampled curves.
            generator: seeded generator for that sampling (on the filter model's device).
        """

    @abstractmethod
    def __call__(self, sweep: Sweep, screw_moves: torch.Tensor) -> torch.Tensor:
        """``(n, dim)`` features of ``sweep``; ``screw_moves`` is ``(n, m)``, screws relative to the episode start."""

    def state_dict(self) -> dict[str, Any]:
        """What must be stored with a trained policy to observe the same way again (empty if nothing)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned; a later ``setup`` then checks it instead of refitting."""
        if state:
            raise ValueError(f"{type(self).__name__} keeps no state, got keys {sorted(state)}")
