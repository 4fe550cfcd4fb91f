"""What every agent is: observations in, screw moves out, batched over environments.

Three families share this interface and the same evaluation protocol:

- learners driven step by step by the training loop (DDPG, TD3, DQN): ``observe`` stores a
  batch of transitions and runs the updates its update-to-data ratio asks for;
- learners with their own loop (PPO through rsl-rl): ``train_with`` drives the environment;
- tuners that do not learn (random search, coordinate search): ``learns = False``; they read the
  measured curve (``observations["s11_db"]``, ``observations["margin_db"]``) and keep per-env state,
  reset by ``reset(env_ids)`` at episode starts.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import torch
from tensordict import TensorDict

from tunekit.contracts import EnvInfo


class Agent(ABC):
    """An agent component. Constructor parameters are its recipe parameters (see registry)."""

    learns: bool = True
    """False for tuners that only search (no training phase)."""

    def setup(self, env_info: EnvInfo, seed: int) -> None:
        """Build networks and buffers for this environment; called once before training."""
        self.env_info = env_info
        self.seed = seed

    @abstractmethod
    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        """``(n, m)`` actions in [action_low, action_high] for a batch of observations."""

    def reset(self, env_ids: torch.Tensor) -> None:
        """Episodes start anew for ``env_ids`` (stateful tuners forget their search there)."""

    def observe(
        self,
        observations: TensorDict,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_observations: TensorDict,
        terminated: torch.Tensor,
        dones: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """Store one vector step of ``n`` transitions and run the updates it pays for.

        Called by the training loop after every ``env.step`` for agents driven step by step
        (``learns`` true and no ``train_with``).

        Args:
            observations: what ``act`` saw.
            actions: ``(n, m)`` what ``act`` returned (exploration included).
            rewards: ``(n,)`` weighted reward sum.
            next_observations: the state each action led to; for an env that ended its episode and
                auto-reset, its *terminal* observation, not the new episode's first one.
            terminated: ``(n,)`` bool, the episode ended in a terminal state (spec met): do not
                bootstrap. A time-out is not terminal.
            dones: ``(n,)`` bool, the episode ended (terminal or time-out) and the env has reset.

        Returns:
            Scalars to log (``loss/critic``, ...), as 0-d tensors so nothing syncs a GPU; empty when
            no update ran.
        """
        return {}

    def q_values(self, observations: TensorDict) -> torch.Tensor | None:
        """``(n,)`` the critic's value of the greedy action, for the fixed-state Q curve
        (the paper's Fig. 10b); None for agents without a critic."""
        return None

    # Agents with their own loop (PPO through rsl-rl) define
    #
    #     def train_with(self, env, loop) -> None
    #
    # and drive ``env`` (the training env, rsl-rl VecEnv contract) themselves until ``loop.done``.
    # Every ``env.step`` they make is counted and logged by the loop (episode rows, periodic tests,
    # checkpoints); a step past the budget raises ``tunekit.experiment.loop.StopTraining``, which
    # the loop catches, so an external runner cannot overrun. ``loop.log({...})`` adds the agent's own
    # scalars to metrics.jsonl and TensorBoard. See ``tunekit.experiment.loop.TrainingLoop``.

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit: networks, optimisers, buffers, RNG states."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""


def check_checkpoint(algorithm: str, state: dict[str, Any], env_info: EnvInfo) -> None:
    """Refuse an agent checkpoint saved by another algorithm, or for another observation or screw count.

    Agents store ``{"algorithm": ..., "spec": env_info_summary(env_info)}`` in their ``state_dict``
    (the key keeps its old name: checkpoints on disk hold it) and call this first in ``load_state_dict``.
    """
    from tunekit.errors import TunekitError

    if state.get("algorithm") != algorithm:
        raise TunekitError(f"{algorithm}: the checkpoint was saved by {state.get('algorithm')!r}, not by {algorithm!r}")
    saved = state.get("spec", {})
    for key, now in (("observation_dim", env_info.observation_dim), ("num_screws", env_info.num_screws)):
        if saved.get(key) != now:
            raise TunekitError(
                f"{algorithm}: the checkpoint was trained with {key} = {saved.get(key)}, this environment has {now}; "
                "it belongs to another filter or observation"
            )


def env_info_summary(env_info: EnvInfo) -> dict[str, int]:
    """What ``check_checkpoint`` compares, for an agent's ``state_dict``."""
    return {"observation_dim": env_info.observation_dim, "num_screws": env_info.num_screws, "num_envs": env_info.num_envs}
