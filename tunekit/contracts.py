"""The contracts packages meet on: what an agent is told of its env, what agents and observations
offer, and what an evaluation returns.

Everything here sits in the core, so ``env``, ``agents``, ``transfer``, ``hardware`` and
``experiment`` import it downward. The base classes that built-in components derive from
(``tunekit.agents.base.Agent``, ``tunekit.observations.base.Observation``) satisfy these protocols;
a plugin's class may derive from them or only match the protocol.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    import torch
    from tensordict import TensorDict


@dataclass
class EnvInfo:
    """What an agent needs to know of the environment to build its networks.

    Attributes:
        num_envs: environments stepped together.
        num_screws: action dimension m.
        observation_dim: length of ``observations["policy"]``.
        num_points: length of the measured curve ``observations["s11_db"]``.
        max_steps: steps per episode before a time-out.
        step_size: screw move at action 1.0, normalised screw units.
        action_low: ``(m,)`` lower action bound (-1 unless narrowed per screw).
        action_high: ``(m,)`` upper action bound.
        device: torch device of every tensor exchanged.
        passband: ``(P,)`` bool, the points of ``observations["s11_db"]`` inside the spec's
            passband (what a technician reads off the VNA's limit lines); None when unknown.
        filter_model: the recipe's simulated filter (its design and screw model), for tuners that
            work from a model of the filter; on a bench this is the simulator, not the bench.
    """

    num_envs: int
    num_screws: int
    observation_dim: int
    num_points: int
    max_steps: int
    step_size: float
    action_low: torch.Tensor
    action_high: torch.Tensor
    device: torch.device
    passband: torch.Tensor | None = None
    filter_model: Any = None


@runtime_checkable
class AgentProtocol(Protocol):
    """What the step loop, the evaluation protocol and ``load_trained`` call on an agent.

    ``learns`` is False for tuners that only search. An agent that drives its own loop (PPO through
    rsl-rl) also has ``train_with(env, loop)``.
    """

    learns: bool

    def setup(self, env_info: EnvInfo, seed: int) -> None: ...

    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor: ...

    def reset(self, env_ids: torch.Tensor) -> None: ...

    def observe(self, observations: TensorDict, actions: torch.Tensor, rewards: torch.Tensor,
                next_observations: TensorDict, terminated: torch.Tensor,
                dones: torch.Tensor) -> dict[str, torch.Tensor]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@runtime_checkable
class ObservationProtocol(Protocol):
    """What the env calls on an observation: ``setup`` once, then ``(sweep, screw_moves) -> (n, dim)``."""

    dim: int

    def setup(self, filter_model: Any, units: TensorDict, generator: torch.Generator) -> None: ...

    def __call__(self, sweep: Any, screw_moves: torch.Tensor) -> torch.Tensor: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def finite_or_none(value: float | None) -> float | None:
    """``value``, or None where it is None, NaN or infinite (JSON has no NaN)."""
    return None if value is None or not math.isfinite(value) else value


@dataclass
class EpisodeResults:
    """Per-episode lists of an evaluation, in episode order (``None`` entries where unknown)."""

    unit_seed: list[int]
    steps: list[int]
    success: list[bool]
    returns: list[float]
    final_return_loss_db: list[float]
    limit_hits: list[int]
    oracle_steps: list[int | None]
    steps_to_zstar: list[int | None]

    def as_dict(self) -> dict[str, list]:
        """The lists under the keys run folders store (``return``, not ``returns``)."""
        return {"unit_seed": self.unit_seed, "steps": self.steps, "success": self.success, "return": self.returns,
                "final_return_loss_db": self.final_return_loss_db, "limit_hits": self.limit_hits,
                "oracle_steps": self.oracle_steps, "steps_to_zstar": self.steps_to_zstar}


ORACLE_FIELDS = ("oracle_steps_mean", "oracle_steps_median", "oracle_steps_p90", "steps_to_zstar_mean",
                 "steps_over_oracle_mean", "steps_over_oracle_median", "steps_over_oracle_p90")  # None when unknown


@dataclass
class EvalResult:
    """What one run of the evaluation protocol measured (``tunekit.env.evaluation.evaluate``).

    Steps are counted per episode; ``steps_*`` over the successful episodes only (NaN if none),
    ``steps_all_*`` over all episodes with a failure counted as ``max_steps``. Return losses are the
    worst in-band return loss at the episode's end, dB. The oracle fields are None for filter models
    that do not know their tuned screws.
    """

    episodes: int
    max_steps: int
    seed: int
    unit_seeds: list[int]  # the pool of units cycled through
    units: str  # "held-out" or "training"
    num_units: int  # distinct units
    success_rate: float
    steps_mean: float
    steps_median: float
    steps_p90: float
    steps_all_mean: float
    steps_all_median: float
    steps_all_p90: float
    final_return_loss_db_mean: float
    final_return_loss_db_median: float
    final_return_loss_db_p10: float
    limit_hits_mean: float  # refused screw moves per episode
    limit_hit_rate: float  # per screw-step
    invalid_actions: int  # action entries that were NaN or outside [-1, 1], in total
    return_mean: float  # weighted reward sum per episode
    per_episode: EpisodeResults
    oracle_steps_mean: float | None = None  # the z*-aware straight-line tuner stopping at the first pass
    oracle_steps_median: float | None = None
    oracle_steps_p90: float | None = None
    steps_to_zstar_mean: float | None = None  # full steps to reach z* exactly (the old oracle)
    steps_over_oracle_mean: float | None = None  # successful episodes, steps / max(oracle, 1)
    steps_over_oracle_median: float | None = None
    steps_over_oracle_p90: float | None = None

    @property
    def successes(self) -> int:
        return int(sum(self.per_episode.success))

    def scalars(self) -> dict[str, Any]:
        """Every scalar figure (the ``eval`` row of metrics.jsonl); oracle figures only where known."""
        out: dict[str, Any] = {}
        for name in ("episodes", "max_steps", "seed", "unit_seeds", "units", "num_units", "success_rate",
                     "steps_mean", "steps_median", "steps_p90", "steps_all_mean", "steps_all_median", "steps_all_p90",
                     "final_return_loss_db_mean", "final_return_loss_db_median", "final_return_loss_db_p10",
                     "limit_hits_mean", "limit_hit_rate", "invalid_actions", "return_mean"):
            out[name] = getattr(self, name)
        for name in ORACLE_FIELDS:
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out

    def summary(self) -> dict[str, Any]:
        """The ``eval`` block of summary.json (NaN as null; the oracle ratios when the oracle is known)."""
        per = self.per_episode
        out = {
            "success_rate": self.success_rate,
            "mean_steps": finite_or_none(self.steps_mean),
            "median_steps": finite_or_none(self.steps_median),
            "p90_steps": finite_or_none(self.steps_p90),
            "mean_steps_all": self.steps_all_mean,
            "episodes": self.episodes,
            "units": self.units,
            "num_units": self.num_units,
            "max_steps": self.max_steps,
            "seed": self.seed,
            "final_return_loss_db_mean": self.final_return_loss_db_mean,
            "limit_hits_mean": self.limit_hits_mean,
            "return_mean": self.return_mean,
        }
        if self.oracle_steps_mean is not None:
            ok = [i for i, s in enumerate(per.success) if s]
            oracle_ok = [max(per.oracle_steps[i], 1) for i in ok]
            out["oracle_steps_mean"] = self.oracle_steps_mean
            out["oracle_steps_p90"] = self.oracle_steps_p90
            out["steps_to_zstar"] = self.steps_to_zstar_mean
            # Mean steps of the successful episodes over the oracle's mean on the same episodes.
            out["oracle_ratio"] = (statistics.fmean(per.steps[i] for i in ok) / statistics.fmean(oracle_ok)) if ok else None
            # Mean steps of all episodes (a failure counted at the step limit) over the oracle's mean.
            out["oracle_ratio_all"] = self.steps_all_mean / max(self.oracle_steps_mean, 1e-9)
            out["steps_over_oracle_mean"] = finite_or_none(self.steps_over_oracle_mean)
            out["steps_over_oracle_median"] = finite_or_none(self.steps_over_oracle_median)
        return out
