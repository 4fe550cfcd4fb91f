"""Typed settings of the recipe tables that are not components: ``[env]``, ``[train]``, ``[eval]``."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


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
    torch_threads: Annotated[
        int | None,
        Field(ge=1, description="CPU threads torch may use while training (1 avoids oversubscription on a "
                                "shared machine; none keeps torch's default)"),
    ] = 1


class EvalSettings(Settings):
    """``[eval]``: the final evaluation protocol, the same for every agent."""

    episodes: Annotated[int, Field(ge=1, description="test episodes from seeded random starts")] = 100
    max_steps: Annotated[int | None, Field(ge=1, description="steps per test episode; default [env].max_steps")] = None
    seed: Annotated[int, Field(description="seed of the test starts, shared by every agent")] = 12345
    unit_seeds: Annotated[
        list[int] | None, Field(description="units to test on (cycled); default the training unit")
    ] = None
    num_envs: Annotated[int, Field(ge=1, description="test episodes run side by side")] = 100


class Objective(Settings):
    """One objective of a study: a key of ``summary.json`` and its direction."""

    metric: Annotated[str, Field(description="dotted summary key, e.g. eval.success_rate")]
    direction: Literal["maximize", "minimize"] = "maximize"


class ParameterRange(Settings):
    """The range of one searched recipe field.

    Floats and ints take ``low``/``high`` (``log`` for a log scale, ``step`` for a grid); a
    categorical takes ``choices``. ``type`` is inferred (ints when low and high are ints).
    """

    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: list[float | int | str | bool] | None = None
    type: Literal["float", "int", "categorical"] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "ParameterRange":
        if self.choices is not None:
            if self.low is not None or self.high is not None:
                raise ValueError("give either choices or low/high, not both")
            if not self.choices:
                raise ValueError("choices must not be empty")
            self.type = "categorical"
            return self
        if self.low is None or self.high is None:
            raise ValueError("a range needs low and high (or choices for a categorical)")
        if self.low > self.high:
            raise ValueError(f"low ({self.low}) is greater than high ({self.high})")
        if self.log and self.low <= 0:
            raise ValueError(f"a log range needs low > 0, got low = {self.low}")
        if self.log and self.step is not None:
            raise ValueError("log and step cannot be combined")
        if self.type is None:
            ints = isinstance(self.low, int) and isinstance(self.high, int) and not isinstance(self.step, float)
            self.type = "int" if ints else "float"
        return self


class TuneSettings(Settings):
    """``[tune]``: an optuna search over recipe fields (reward weights, hyper-parameters)."""

    objectives: Annotated[list[Objective], Field(min_length=1, description="what the study optimises")]
    space: Annotated[dict[str, ParameterRange], Field(min_length=1, description="dotted recipe path -> range")]
    trials: Annotated[int, Field(ge=1, description="trials in the study, over all workers")] = 20
    sampler: Literal["tpe", "random", "cmaes", "nsga2", "qmc"] = "tpe"
    pruner: Literal["median", "hyperband", "none"] = "median"
    seed: Annotated[int, Field(description="sampler seed")] = 0
    study: Annotated[str | None, Field(description="study name; default the recipe name")] = None
    heartbeat_s: Annotated[int, Field(ge=1, description="worker heartbeat period, s")] = 30
    grace_s: Annotated[int, Field(ge=2, description="a running trial without heartbeat this long is stale, s")] = 120
    max_retry: Annotated[int, Field(ge=0, description="times a stale trial is retried")] = 2
