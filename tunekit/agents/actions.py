"""Per-screw action bounds: the actor works in [-1, 1], the environment in [low, high] per screw."""

from __future__ import annotations

import torch

from tunekit.agents.base import EnvInfo
from tunekit.errors import TunekitError


class ActionBounds:
    """Affine map between the actor's ``u`` in ``[-1, 1]^m`` and env actions in ``[low, high]``.

    Bounds are ``(m,)`` tensors, one entry per screw, never collapsed to a scalar.

    Args:
        spec: the environment (its ``action_low`` / ``action_high``).
        device: where the bound tensors live.
        agent: agent name, for error messages.
    """

    def __init__(self, env_info: EnvInfo, device: torch.device, agent: str):
        low = torch.as_tensor(env_info.action_low).to(device, torch.float32)
        high = torch.as_tensor(env_info.action_high).to(device, torch.float32)
        m = env_info.num_screws
        if low.shape != (m,) or high.shape != (m,):
            raise TunekitError(
                f"{agent}: the environment's action bounds have shapes {tuple(low.shape)} and {tuple(high.shape)}; "
                f"a continuous agent needs one bound per screw, shape ({m},)"
            )
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (high > low).all()):
            raise TunekitError(
                f"{agent} drives continuous screw moves and needs finite bounds with high > low for every screw; "
                f"the environment gives low = {low.tolist()}, high = {high.tolist()}"
            )
        self.low, self.high = low, high
        self.center, self.half = (high + low) / 2, (high - low) / 2

    def to_env(self, u: torch.Tensor) -> torch.Tensor:
        """``(n, m)`` env actions of actor outputs in [-1, 1]."""
        return self.center + self.half * u

    def to_unit(self, actions: torch.Tensor) -> torch.Tensor:
        """``(n, m)`` actor units of env actions, clipped to [-1, 1]."""
        return ((actions.to(self.center.device, torch.float32) - self.center) / self.half).clamp(-1.0, 1.0)
