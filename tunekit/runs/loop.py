"""The one loop that steps an agent through a batched env while it learns (DDPG, TD3, DQN).

Training (``tunekit.experiment.training``) and the fine-tune baseline of ``tunekit transfer`` both
run it; what they do with each step (count, log, test, checkpoint) is the ``record`` callback.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from tunekit.contracts import AgentProtocol

Record = Callable[[torch.Tensor, torch.Tensor, dict[str, Any], dict[str, torch.Tensor]], None]


def step_loop(env, agent: AgentProtocol, done: Callable[[], bool], record: Record) -> None:
    """Step ``agent`` in ``env`` (auto-resetting) until ``done()``.

    Each vector step: ``act(obs, explore=True)``, ``env.step``, then ``observe`` with the *terminal*
    observation of envs that auto-reset and ``terminated`` true only where the spec was met, ``reset``
    of the envs that finished, and ``record(rewards, dones, extras, losses)`` (``(n,)`` tensors, the
    env's extras, the agent's losses).
    """
    obs = env.get_observations()
    while not done():
        actions = agent.act(obs, explore=True)
        next_obs, rewards, dones, extras = env.step(actions)
        # Only a met spec ends the MDP; a time-out bootstraps from the state it cut off.
        terminated = extras["terminated"] & dones
        losses = agent.observe(obs, actions, rewards, extras["final_observation"], terminated, dones)
        if dones.any():
            agent.reset(dones.nonzero().squeeze(1))
        record(rewards, dones, extras, losses)
        obs = next_obs
