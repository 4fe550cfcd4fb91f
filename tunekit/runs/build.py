"""Build everything a recipe composes on one device: filter, observation, rewards, env, agent."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from tunekit.agents.base import Agent
from tunekit.contracts import EnvSpec
from tunekit.env.build import env_from_recipe, env_spec
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError
from tunekit.recipe import Recipe


@dataclass
class Built:
    """Everything a recipe composes, built on one device."""

    recipe: Recipe
    filter_model: Any
    observation: Any
    rewards: dict[str, tuple[float, Any]]
    env: TuningEnv
    agent: Agent
    spec: EnvSpec
    device: torch.device


def build(recipe: Recipe, device: str, observation_state: dict[str, Any] | None = None,
          num_envs: int | None = None) -> Built:
    """Build filter, observation (loading ``observation_state`` instead of fitting), rewards, env, agent.

    Args:
        recipe: the validated recipe.
        device: torch device of every component.
        observation_state: a stored observation fit (PCA basis) to reuse.
        num_envs: override of ``[env].num_envs`` (evaluation needs no training batch).
    """
    for table in ("filter", "agent"):
        recipe.component(table)
    settings = {} if num_envs is None else {"num_envs": num_envs}
    try:
        env = env_from_recipe(recipe, device=device, observation_state=observation_state, **settings)
    except (KeyError, ValueError) as exc:  # a stored observation state that does not fit
        raise TunekitError(f"observation: the stored observation state does not fit this observation ({exc})") from None
    filter_model, observation, rewards = env.filter, env.observation, env.rewards
    spec = env_spec(env)
    agent_spec = recipe.component("agent")
    agent = agent_spec.build(device=device)
    if not isinstance(agent, Agent):
        raise TunekitError(f"[agent] kind = {agent_spec.component.name!r}: {type(agent).__name__} is not a tunekit Agent")
    try:
        agent.setup(spec, recipe.seed)
    except TunekitError as exc:
        raise TunekitError(f"[agent] kind = {agent_spec.component.name!r} cannot drive this environment: {exc}") from None
    return Built(recipe, filter_model, observation, rewards, env, agent, spec, torch.device(device))


def fingerprint(built: Built) -> dict[str, Any]:
    """What a checkpoint must agree on with the env it is loaded into."""
    f = built.filter_model.frequencies_mhz
    return {
        "filter": built.recipe.component("filter").resolved(),
        "agent": built.recipe.component("agent").component.name,
        "num_screws": built.spec.num_screws,
        "observation_dim": built.spec.observation_dim,
        "num_points": built.spec.num_points,
        "frequencies_mhz": [float(f[0]), float(f[-1])],
    }
