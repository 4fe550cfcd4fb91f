"""Build everything a recipe composes on one device: filter, observation, rewards, env, agent."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from tunekit.agents.base import Agent
from tunekit.contracts import EnvInfo
from tunekit.env.build import env_from_recipe, env_info_of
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
    env_info: EnvInfo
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
    except (KeyError, ValueError, TypeError, RuntimeError, AttributeError, IndexError) as exc:
        if observation_state is None and not isinstance(exc, KeyError | ValueError):
            raise  # not about a stored state: the component's own failure
        detail = str(exc).splitlines()[0][:300] if str(exc) else type(exc).__name__
        raise TunekitError(f"observation: the stored observation state does not fit this observation ({detail})") from None
    filter_model, observation, rewards = env.filter, env.observation, env.rewards
    env_info = env_info_of(env)
    agent_table = recipe.component("agent")
    agent = agent_table.build(device=device)
    if not isinstance(agent, Agent):
        raise TunekitError(f"[agent] kind = {agent_table.component.name!r}: {type(agent).__name__} is not a tunekit Agent")
    try:
        agent.setup(env_info, recipe.seed)
    except TunekitError as exc:
        raise TunekitError(f"[agent] kind = {agent_table.component.name!r} cannot drive this environment: {exc}") from None
    return Built(recipe, filter_model, observation, rewards, env, agent, env_info, torch.device(device))


def fingerprint(built: Built) -> dict[str, Any]:
    """What a checkpoint must agree on with the env it is loaded into."""
    f = built.filter_model.frequencies_mhz
    return {
        "filter": built.recipe.component("filter").resolved(),
        "agent": built.recipe.component("agent").component.name,
        "num_screws": built.env_info.num_screws,
        "observation_dim": built.env_info.observation_dim,
        "num_points": built.env_info.num_points,
        "frequencies_mhz": [float(f[0]), float(f[-1])],
        **resolved_tables(built.recipe),
    }


def resolved_tables(recipe: Recipe) -> dict[str, Any]:
    """The observation and reward tables a run used, every parameter resolved (defaults filled in).

    Checkpoints written before they were recorded lack these keys; ``check_fingerprint`` and
    ``check_resumable`` then compare what those checkpoints hold and nothing more.
    """
    return {"observation": recipe.component("observation").resolved(),
            "rewards": {name: table.resolved() for name, table in recipe.rewards.items()}}
