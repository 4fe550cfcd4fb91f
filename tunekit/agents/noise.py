"""Exploration: noise processes added to a deterministic policy's actions, and their annealing.

The paper (Wang & Ou 2022, Table A1) anneals an exploration rate epsilon from 1 over 100,000 frames;
the action is ``mu(s) + epsilon * noise``. A *frame* is one transition, so with ``num_envs``
environments a vector step advances the schedule by ``num_envs`` frames.

Noise processes draw from a generator the agent owns, so exploration is reproducible and its state
travels in the agent's checkpoint.

``paper`` is the noise of the Keras DDPG code whose names the paper's Table A1 uses
(yanpanlau/DDPG-Keras-Torcs, ``OU.py`` and ``ddpg.py``): despite its "OU" name it keeps no state;
each step it draws ``theta * (mu - u) + sigma * N(0, 1)`` from the actor's *current* action ``u``,
so at epsilon = 1 it pulls the action toward ``mu`` by the fraction ``theta`` and adds white noise.
"""

from __future__ import annotations

from typing import Any

import torch

from tunekit.agents.params import NoiseKind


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

    def sample(self, generator: torch.Generator | None = None, rows: int | None = None,
               actions: torch.Tensor | None = None) -> torch.Tensor:
        """``(num_envs, m)`` noise (or ``(rows, m)``); ``actions`` is not used."""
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

    def sample(self, generator: torch.Generator | None = None, rows: int | None = None,
               actions: torch.Tensor | None = None) -> torch.Tensor:
        """``(num_envs, m)``: the next state of every env's process; ``actions`` is not used."""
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


class PaperNoise:
    """The Keras DDPG code's "OU" noise: ``theta * (mu - u) + sigma * N(0, 1)`` from the current action ``u``.

    ``OU.function(x, mu, theta, sigma)`` of yanpanlau/DDPG-Keras-Torcs, which ``ddpg.py`` calls with
    the actor's output ``x`` and scales by ``max(epsilon, 0)``; the action is ``u + epsilon * noise``.
    With ``theta = 1`` and epsilon = 1 the action is ``mu + sigma * N(0, 1)``, whatever the actor
    says; as epsilon falls the actor's own action takes over. Memoryless, so ``reset`` does nothing.

    Args:
        theta: ``(m,)`` or scalar pull toward ``mu``, a fraction of the distance per step.
        mu: ``(m,)`` or scalar action the noise pulls toward, in the actor's ``[-1, 1]`` units.
        sigma: ``(m,)`` or scalar standard deviation of the white part, in the actor's units.
        num_envs: rows drawn per call.
        num_actions: columns (screws).
        device: where the noise is drawn.
    """

    def __init__(self, theta: torch.Tensor | float | tuple[float, ...], mu: torch.Tensor | float | tuple[float, ...],
                 sigma: torch.Tensor | float | tuple[float, ...], num_envs: int, num_actions: int,
                 device: torch.device | str):
        def per_screw(value):
            return torch.as_tensor(value, dtype=torch.float32, device=device).expand(num_actions).clone()

        self.theta, self.mu, self.sigma = per_screw(theta), per_screw(mu), per_screw(sigma)
        self.shape = (num_envs, num_actions)
        self.device = torch.device(device)

    def sample(self, generator: torch.Generator | None = None, rows: int | None = None,
               actions: torch.Tensor | None = None) -> torch.Tensor:
        """``(n, m)`` noise for the ``(n, m)`` current ``actions`` (required)."""
        if actions is None:
            raise ValueError("the paper's noise is drawn from the current actions; pass actions=")
        white = torch.randn(actions.shape, device=self.device, generator=generator)
        return self.theta * (self.mu - actions) + self.sigma * white

    def reset(self, env_ids: torch.Tensor) -> None:
        """The paper's noise has no memory."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


def make_noise(kind: NoiseKind, sigma: torch.Tensor | float, num_envs: int, num_actions: int,
               device: torch.device | str, **kwargs: Any):
    """A noise process by name: ``gaussian``, ``ou`` (``theta=``) or ``paper`` (``theta=``, ``mu=``;
    its ``sigma`` may be per screw)."""
    if kind == "gaussian":
        return GaussianNoise(sigma, num_envs, num_actions, device)
    if kind == "ou":
        return OrnsteinUhlenbeckNoise(sigma, num_envs, num_actions, device, **kwargs)
    if kind == "paper":
        return PaperNoise(kwargs["theta"], kwargs["mu"], sigma, num_envs, num_actions, device)
    raise ValueError(f"unknown noise kind {kind!r}; valid kinds: gaussian, ou, paper")
