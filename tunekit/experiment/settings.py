"""Typed settings of the recipe tables that are not components: ``[env]``, ``[train]``, ``[eval]``."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field


class Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", protected_namespaces=())


class EnvSettings(Settings):
    """``[env]``: how units are stepped during training."""

    num_envs: Annotated[int, Field(ge=1, description="filters stepped together on one device")] = 1
    max_steps: Annotated[int, Field(ge=1, description="steps per episode before a time-out (the paper's T)")] = 200
    step_size: Annotated[float, Field(gt=0, description="screw move at action 1.0, normalised screw units")] = 0.25
    unit_seed: Annotated[int, Field(description="seed of the unit (individual) trained on")] = 0
    randomize_units: Annotated[bool, Field(description="draw a new unit at every reset (domain randomisation)")] = False
    invalid_actions: Annotated[
        Literal["clip", "reject"],
        Field(description="actions outside [-1, 1] or NaN: clip (NaN -> 0) and count, or raise"),
    ] = "clip"


class TrainSettings(Settings):
    """``[train]``: the training budget and bookkeeping."""

    episodes: Annotated[int | None, Field(ge=1, description="training episodes (summed over envs)")] = None
    env_steps: Annotated[int | None, Field(ge=1, description="training env steps (summed over envs)")] = None
    eval_every_episodes: Annotated[int, Field(ge=1, description="test after this many training episodes")] = 4
    eval_episodes: Annotated[int, Field(ge=1, description="test episodes at each periodic test")] = 1
    checkpoint_every_episodes: Annotated[int, Field(ge=1, description="checkpoint period, training episodes")] = 50
    stop_at_success_rate: Annotated[
        float | None, Field(ge=0, le=1, description="stop early once a periodic test reaches this success rate")
    ] = None


class EvalSettings(Settings):
    """``[eval]``: the final evaluation protocol, the same for every agent."""

    episodes: Annotated[int, Field(ge=1, description="test episodes from seeded random starts")] = 100
    max_steps: Annotated[int | None, Field(ge=1, description="steps per test episode; default [env].max_steps")] = None
    seed: Annotated[int, Field(description="seed of the test starts, shared by every agent")] = 12345
    unit_seeds: Annotated[
        list[int] | None, Field(description="units to test on (cycled); default the training unit")
    ] = None
    num_envs: Annotated[int, Field(ge=1, description="test episodes run side by side")] = 100
