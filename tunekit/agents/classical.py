"""Classical tuners: what a practitioner would run instead of RL, counted per measurement.

They see only what a bench measures (``observations["margin_db"]``, ``observations["s11_db"]``)
and move screws by relative amounts, like a technician with a VNA: no screw positions, no model.
Every env step is one move plus one measurement, and that is what they are charged for, so their
step counts compare one to one with an RL policy's.

Each tuner is a per-env state machine held in tensors (no per-env Python loop). A search proposes a
*displacement* from the point it trusts (its *base*): undo the last probe if it failed, plus the next
probe, in action units. A displacement larger than one action is travelled over several steps
(``_pending``); the measurements on the way are not judged. A probe that left the measured curve
exactly as it was hit a screw limit (the env keeps such a screw where it is), so it is not undone.
"""

from __future__ import annotations

from abc import abstractmethod

import math
from typing import Any

import torch
from tensordict import TensorDict

from tunekit.agents.base import Agent, EnvInfo
from tunekit.agents.params import CoordinateSearchParams, RandomSearchParams
from tunekit.registry import validate_params

# A move that changes nothing measurable, dB: the env refused it (screw limit).
_UNCHANGED_DB = 1e-7
# Displacement left over from float round-off is not worth a step.
_RESIDUE = 1e-9


class _MeasuredSearch(Agent):
    """Shared machinery: travel of multi-step displacements, blocked-move detection, bookkeeping."""

    learns = False

    def __init__(self, objective: str = "soft-worst", temperature_db: float = 1.0, device: str = "cpu"):
        self.objective = objective
        self.temperature_db = temperature_db
        self.device = torch.device(device)

    def setup(self, env_info: EnvInfo, seed: int) -> None:
        super().setup(env_info, seed)
        self.device = torch.device(env_info.device)
        self._low = env_info.action_low.to(self.device, torch.float32)
        self._high = env_info.action_high.to(self.device, torch.float32)
        self._generator = torch.Generator(device="cpu").manual_seed(int(seed))
        passband = env_info.passband
        self._passband = None if passband is None else passband.to(self.device).nonzero().squeeze(1)
        if self.objective == "soft-worst" and (self._passband is None or self._passband.numel() == 0):
            self.objective = "worst"  # the env did not say where the passband lies
        self._allocate(env_info.num_envs)

    def _allocate(self, n: int) -> None:
        """Per-env state for ``n`` envs, all at the start of an episode (evaluation may batch
        differently from training, so this also happens when a batch of another size arrives)."""
        m = self.env_info.num_screws
        self._pending = torch.zeros(n, m, device=self.device)
        self._probe = torch.zeros(n, m, device=self.device)  # offset of the current point from the base
        self._fresh = torch.ones(n, dtype=torch.bool, device=self.device)
        self._best = torch.full((n,), -math.inf, device=self.device)
        self._base_curve = torch.zeros(n, self.env_info.num_points, device=self.device)
        self._setup_search(n, m)

    def _setup_search(self, n: int, m: int) -> None:
        """Allocate the subclass's per-env state."""

    def reset(self, env_ids: torch.Tensor) -> None:
        env_ids = env_ids.to(self.device)
        if env_ids.numel() and int(env_ids.max()) >= self._fresh.numel():
            self._allocate(int(env_ids.max()) + 1)
        self._fresh[env_ids] = True
        self._pending[env_ids] = 0.0
        self._probe[env_ids] = 0.0
        self._best[env_ids] = -math.inf
        self._reset_search(env_ids)

    def _reset_search(self, env_ids: torch.Tensor) -> None:
        """Forget the subclass's search state of ``env_ids``."""

    def score(self, observations: TensorDict) -> torch.Tensor:
        """``(n,)`` what the search maximises, dB: the worst in-band margin, or its smooth version.

        ``soft-worst`` is ``-T log sum_j exp(S11_j / T)`` over the passband points minus the spec's
        return loss: a log-sum-exp that tends to the worst point as ``T -> 0`` but still feels the
        other points, so a move that lowers a second dip is not invisible. The spec decides success
        (the env); the score only guides the search.
        """
        margin = observations["margin_db"].to(self.device, torch.float32)
        if self.objective == "worst":
            return margin
        inband = observations["s11_db"].to(self.device, torch.float32)[:, self._passband]
        soft = self.temperature_db * torch.logsumexp(inband / self.temperature_db, dim=1)
        worst = inband.amax(dim=1)
        return margin - (soft - worst)

    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        margin = self.score(observations)
        curve = observations["s11_db"].to(self.device, torch.float32)
        if margin.shape[0] != self._fresh.numel():
            self._allocate(margin.shape[0])
        deciding = self._pending.abs().amax(dim=1) <= _RESIDUE
        fresh = self._fresh & deciding
        judged = deciding & ~fresh
        unchanged = (curve - self._base_curve).abs().amax(dim=1) <= _UNCHANGED_DB
        better = judged & (margin > self._best) & ~unchanged
        failed = judged & ~better
        # A failed probe is undone unless the env refused it (the curve did not move).
        undo = torch.where((failed & ~unchanged)[:, None], -self._probe, torch.zeros_like(self._probe))
        accept = fresh | better
        self._best = torch.where(accept, margin, self._best)
        self._base_curve = torch.where(accept[:, None], curve, self._base_curve)
        probe = self._next_probe(deciding, fresh, better, failed)
        self._probe = torch.where(deciding[:, None], probe, self._probe)
        self._pending = torch.where(deciding[:, None], undo + probe, self._pending)
        self._fresh &= ~deciding
        action = torch.maximum(torch.minimum(self._pending, self._high), self._low)
        self._pending = self._pending - action
        self._pending = torch.where(self._pending.abs() <= _RESIDUE, torch.zeros_like(self._pending), self._pending)
        return action

    @abstractmethod
    def _next_probe(
        self, deciding: torch.Tensor, fresh: torch.Tensor, better: torch.Tensor, failed: torch.Tensor
    ) -> torch.Tensor:
        """``(n, m)`` next probe offset from the base for the ``deciding`` envs, in action units.

        Args:
            deciding: ``(n,)`` envs whose last displacement is complete (a judged measurement).
            fresh: ``(n,)`` envs at the first measurement of an episode (the base is this point).
            better: ``(n,)`` envs whose last probe improved the margin (the base moved there).
            failed: ``(n,)`` envs whose last probe did not improve it (the base stayed).
        """

    def _uniform(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self._generator).to(self.device)


class CoordinateSearch(_MeasuredSearch):
    """Per-screw pattern search on the (soft) worst in-band return loss, with step expansion and halving.

    The way a technician tunes one screw at a time: turn screw k by ``h_k``; if the worst in-band
    return loss improved, keep turning that way (``h_k`` grows by ``expand`` up to ``max_move``);
    if not, undo and try the other way; when neither helps or a run of gains ends, shrink ``h_k``
    (halve it by default) and go to the next screw. When every ``h_k`` has fallen below ``min_move``
    the search sits in a local optimum that fails the spec; it then starts over at ``initial_move``.
    """

    Params = CoordinateSearchParams

    def __init__(self, *, device: str = "cpu", **params: Any):
        p = validate_params(CoordinateSearchParams, params, "agent")
        super().__init__(p.objective, p.temperature_db, device)
        self.initial_move = p.initial_move
        self.max_move = max(p.max_move, p.initial_move)
        self.expand = p.expand
        self.shrink = p.shrink
        self.min_move = p.min_move

    def _setup_search(self, n: int, m: int) -> None:
        self._screw = torch.zeros(n, dtype=torch.long, device=self.device)
        self._sign = torch.ones(n, device=self.device)
        self._gained = torch.zeros(n, dtype=torch.bool, device=self.device)  # this visit improved
        self._flipped = torch.zeros(n, dtype=torch.bool, device=self.device)  # this visit tried both ways
        self._move = torch.full((n, m), self.initial_move, device=self.device)
        self._last_sign = torch.ones(n, m, device=self.device)

    def _reset_search(self, env_ids: torch.Tensor) -> None:
        self._screw[env_ids] = 0
        self._sign[env_ids] = 1.0
        self._gained[env_ids] = False
        self._flipped[env_ids] = False
        self._move[env_ids] = self.initial_move
        self._last_sign[env_ids] = 1.0

    def _next_probe(self, deciding, fresh, better, failed):
        n, m = self._move.shape
        rows = torch.arange(n, device=self.device)
        k = self._screw
        h = self._move[rows, k]
        # A gain: keep going the same way, a little bolder.
        h = torch.where(better, torch.clamp(h * self.expand, max=self.max_move), h)
        # First failure of a visit with no gain yet: turn the same screw the other way.
        flip = failed & ~self._gained & ~self._flipped
        # Otherwise a failure ends the visit: the optimum along this screw is bracketed.
        end = failed & ~flip
        h = torch.where(end, h * self.shrink, h)
        self._move[rows, k] = torch.where(deciding, h, self._move[rows, k])
        self._last_sign[rows, k] = torch.where(end & self._gained, self._sign, self._last_sign[rows, k])
        self._sign = torch.where(flip, -self._sign, self._sign)
        self._gained = (self._gained | better) & ~end
        self._flipped = (self._flipped | flip) & ~end
        k = torch.where(end, (k + 1) % m, k)
        self._screw = k
        self._sign = torch.where(end, self._last_sign[rows, k], self._sign)
        # Stuck in a local optimum: every screw's move has shrunk away, so start wide again.
        stuck = deciding & (self._move < self.min_move).all(dim=1)
        self._move = torch.where(stuck[:, None], torch.full_like(self._move, self.initial_move), self._move)
        probe = torch.zeros(n, m, device=self.device)
        probe[rows, k] = self._sign * self._move[rows, k]
        return probe


class RandomSearch(_MeasuredSearch):
    """Random moves: a pure random walk, or random probes around the best point measured.

    ``walk``: every step moves every screw by a uniform random action in [-1, 1]; the floor that
    says what luck alone achieves. ``keep-best``: each step probes a uniform random move of up to
    ``radius`` per screw from the best point seen this episode; a probe that does not improve the
    worst in-band margin is undone (combined with the next probe). No step adaptation: that is what
    makes it random search rather than an evolution strategy.
    """

    Params = RandomSearchParams

    def __init__(self, *, device: str = "cpu", **params: Any):
        p = validate_params(RandomSearchParams, params, "agent")
        super().__init__(p.objective, p.temperature_db, device)
        self.mode = p.mode
        self.radius = p.radius

    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        if self.mode == "walk":
            n, m = observations["margin_db"].shape[0], self.env_info.num_screws
            return self._low + (self._high - self._low) * self._uniform(n, m)
        return super().act(observations, explore)

    def _next_probe(self, deciding, fresh, better, failed):
        n, m = self._probe.shape
        return self.radius * (2.0 * self._uniform(n, m) - 1.0)
