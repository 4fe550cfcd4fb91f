"""Building a ``TuningEnv`` from component names (registries) or from a validated recipe."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from tunekit.contracts import EnvInfo
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError
from tunekit.recipe import DEFAULT_OBSERVATION, DEFAULT_REWARDS, RewardWeight
from tunekit.registry import validate_params
from tunekit.settings import EnvSettings

PAPER_REWARDS = DEFAULT_REWARDS  # the name this module exported before the recipe held the default


def _build(kind: str, name: str, params: Mapping[str, Any] | None, key: str, **runtime: Any):
    import pydantic

    from tunekit.plugins import registry

    component = registry(kind).get(name)
    try:
        return component.build(dict(params or {}), **runtime)
    except pydantic.ValidationError as exc:
        problems = "; ".join(f"{key}.{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise TunekitError(f"{key} ({name}): {problems}") from None


def build_rewards(rewards: Mapping[str, Mapping[str, Any]] | None, device: str | torch.device = "cpu") -> dict:
    """``{name: (weight, term)}`` from recipe-style tables ``{name: {"kind": ..., "weight": ..., **params}}``
    (``kind`` defaults to the name, ``weight`` as in a recipe; None: ``tunekit.recipe.DEFAULT_REWARDS``)."""
    out = {}
    for name, table in (DEFAULT_REWARDS if rewards is None else rewards).items():
        table = dict(table)
        kind = table.pop("kind", name)
        weight = validate_params(RewardWeight, {k: table.pop(k) for k in RewardWeight.model_fields if k in table},
                                 f"reward.{name}")
        out[name] = (weight.weight, _build("reward", kind, table, f"reward.{name}", device=device))
    return out


def build_env(
    filter: str = "coupling-matrix",
    filter_params: Mapping[str, Any] | None = None,
    observation: str = DEFAULT_OBSERVATION["kind"],
    observation_params: Mapping[str, Any] | None = None,
    rewards: Mapping[str, Mapping[str, Any]] | None = None,
    settings: EnvSettings | Mapping[str, Any] | None = None,
    *,
    preset: str | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
    observation_state: Mapping[str, Any] | None = None,
    auto_reset: bool = True,
    first_env_id: int = 0,
    **env_settings: Any,
) -> TuningEnv:
    """A ``TuningEnv`` from registered component names, as a recipe would name them.

    Args:
        filter: filter model kind; ``filter_params`` its parameters (``preset`` is a shortcut for
            ``filter_params["preset"]``).
        observation: observation kind; ``observation_params`` its parameters;
            ``observation_state`` a stored ``state_dict()`` (e.g. a fitted PCA basis) to reuse.
        rewards: ``{name: {"kind": ..., "weight": ..., **params}}``; default the paper's
            goal + limit + 10 * direction.
        settings: ``[env]`` settings; ``env_settings`` keywords (``num_envs=64``) override fields.
        seed, device, auto_reset, first_env_id: passed to ``TuningEnv``.
    """
    filter_params = dict(filter_params or {})
    if preset is not None:
        filter_params["preset"] = preset
    model = _build("filter", filter, filter_params, "filter", device=device)
    obs = _build("observation", observation, observation_params, "observation", device=device)
    if observation_state:
        obs.load_state_dict(dict(observation_state))
    base = settings if isinstance(settings, EnvSettings) else EnvSettings(**dict(settings or {}))
    if env_settings:
        base = EnvSettings(**{**base.model_dump(), **env_settings})
    return TuningEnv(
        model, obs, build_rewards(rewards, device), base,
        seed=seed, device=device, auto_reset=auto_reset, first_env_id=first_env_id,
    )


def env_from_recipe(recipe, device: str | torch.device = "cpu", observation_state: Mapping[str, Any] | None = None, **changes: Any) -> TuningEnv:
    """The training env of a validated ``tunekit.recipe.Recipe`` (whose observation and reward terms
    the recipe defaults where the file has none).

    ``changes`` override ``[env]`` fields or ``TuningEnv`` keywords (``seed``, ``auto_reset``,
    ``first_env_id``, ``unit_seeds``).
    """
    model = recipe.build("filter", device=device)
    obs = recipe.build("observation", device=device)
    if observation_state:
        obs.load_state_dict(dict(observation_state))
    rewards = {name: (spec.weight, spec.build(device=device)) for name, spec in recipe.rewards.items()}
    fields = set(EnvSettings.model_fields)
    settings = EnvSettings(**{**recipe.env.model_dump(), **{k: v for k, v in changes.items() if k in fields}})
    kwargs = {"seed": recipe.seed, **{k: v for k, v in changes.items() if k not in fields}}
    return TuningEnv(model, obs, rewards, settings, device=device, **kwargs)


def env_info_of(env: TuningEnv) -> EnvInfo:
    """What an agent needs to know of ``env``: batch, screws, feature length, per-screw action bounds."""
    m = env.num_actions
    return EnvInfo(
        num_envs=env.num_envs,
        num_screws=m,
        observation_dim=int(env.observation.dim),
        num_points=int(env.filter.frequencies_mhz.numel()),
        max_steps=env.max_episode_length,
        step_size=float(env.step_size),
        action_low=-torch.ones(m, device=env.device),
        action_high=torch.ones(m, device=env.device),
        device=env.device,
        passband=env.spec.passband_mask(env.filter.frequencies_mhz.to(env.device)),
        filter_model=env.filter,
    )
