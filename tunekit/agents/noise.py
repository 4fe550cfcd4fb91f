"""Exploration: noise processes added to a deterministic policy's actions, and their annealing.

The paper (Wang & Ou 2022, Table A1) anneals an exploration rate epsilon from 1 over 100,000 frames;
the action is ``mu(s) + epsilon * noise``. A *frame* is one transition, so with ``num_envs``
environments a vector step advances the schedule by ``num_envs`` frames.

Noise processes draw from a generator the agent owns, so exploration is reproducible and its state
travels in the agent's checkpoint.
"""

from __future__ import annotations

from typing import Any, Literal

import torch

NoiseKind = Literal["gaussian", "ou"]


class LinearSchedule:
    """``start`` at frame 0, then linearly to ``end`` at ``frames``, constant after.

    Args:
        start: value at frame 0 (the paper's epsilon = 1).
        end: value from ``frames`` on.
        frames: frames over which to anneal (the paper's EXPLORE = 100,000); 0 means ``end`` at once.
    """

    def __init__(self, start: float = 1.0, end: float = 0.0, frames: int = 100_000):
        self.start, self.end, self.frames = float(start), float(end), int(frames)

    def __call__(self, frame: int) -> float:
        if self.frames <= 0:
            return self.end
        fraction = min(max(frame, 0) / self.frames, 1.0)
        return self.start + (self.end - self.start) * fraction


class GaussianNoise:
    """Independent ``N(0, sigma^2)`` per env and screw at every step.

    Args:
        sigma: ``(m,)`` or scalar standard deviation, in action units.
        num_envs: rows drawn per call.
        num_actions: columns (screws).
        device: where the noise is drawn.
    """

    def __init__(self, sigma: torch.Tensor | float, num_envs: int, num_actions: int, device: torch.device | str):
        self.sigma = torch.as_tensor(sigma, dtype=torch.float32, device=device).expand(num_actions).clone()
        self.shape = (num_envs, num_actions)
        self.device = torch.device(device)

    def sample(self, generator: torch.Generator | None = None, rows: int | None = None) -> torch.Tensor:
        """``(num_envs, m)`` noise (or ``(rows, m)``)."""
        shape = (rows if rows is not None else self.shape[0], self.shape[1])
        return torch.randn(shape, device=self.device, generator=generator) * self.sigma

    def reset(self, env_ids: torch.Tensor) -> None:
        """Gaussian noise has no memory."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


class OrnsteinUhlenbeckNoise:
    """Temporally correlated noise ``x <- x + theta (0 - x) dt + sigma sqrt(dt) N(0, 1)``, per env.

    The process restarts at 0 for envs whose episode starts (``reset``).

    Args:
        sigma: ``(m,)`` or scalar diffusion, in action units.
        num_envs: environments (one process each).
        num_actions: screws.
        device: where the state lives.
        theta: mean reversion rate.
        dt: time step.
    """

    def __init__(self, sigma: torch.Tensor | float, num_envs: int, num_actions: int, device: torch.device | str,
                 theta: float = 0.15, dt: float = 1.0):
        self.sigma = torch.as_tensor(sigma, dtype=torch.float32, device=device).expand(num_actions).clone()
        self.theta, self.dt = float(theta), float(dt)
        self.device = torch.device(device)
        self.x = torch.zeros(num_envs, num_actions, device=self.device)

    def sample(self, generator: torch.Generator | None = None, rows: int | None = None) -> torch.Tensor:
        if rows is not None and rows != self.x.shape[0]:
            raise ValueError(f"OU noise keeps one process per env ({self.x.shape[0]}), asked for {rows} rows")
        step = torch.randn(self.x.shape, device=self.device, generator=generator)
        self.x = self.x - self.theta * self.x * self.dt + self.sigma * (self.dt**0.5) * step
        return self.x

    def reset(self, env_ids: torch.Tensor) -> None:
        self.x[env_ids] = 0.0

    def state_dict(self) -> dict[str, Any]:
        return {"x": self.x.cpu().clone()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "x" in state:
            self.x = state["x"].to(self.device).clone()


def make_noise(kind: NoiseKind, sigma: torch.Tensor | float, num_envs: int, num_actions: int,
               device: torch.device | str, **kwargs: Any):
    """A noise process by name: ``gaussian`` or ``ou``."""
    if kind == "gaussian":
        return GaussianNoise(sigma, num_envs, num_actions, device)
    if kind == "ou":
        return OrnsteinUhlenbeckNoise(sigma, num_envs, num_actions, device, **kwargs)
    raise ValueError(f"unknown noise kind {kind!r}; valid kinds: gaussian, ou")
