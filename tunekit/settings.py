"""Typed settings of the recipe tables that are not components: ``[env]``, ``[train]``, ``[eval]``."""

from __future__ import annotations

import re
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from tunekit.limits import (MAX_ENV_STEPS, MAX_EPISODES, MAX_EVAL_EPISODES, MAX_HIDDEN_LAYERS, MAX_HIDDEN_WEIGHTS,
                            MAX_LAYER_WIDTH, MAX_LIST_ITEMS, UNIT_SEED_LIMIT)

#: torch devices a recipe, a run folder and ``--device`` may name
DEVICE_PATTERN = re.compile(r"^(cpu|cuda(:\d+)?|mps)$")
DEVICE_RULE = "use 'cpu', 'cuda', 'cuda:N' or 'mps'"


def _bounded_network(widths):
    weights = sum(a * b for a, b in zip(widths, widths[1:]))
    if weights > MAX_HIDDEN_WEIGHTS:
        raise ValueError(f"hidden layers {list(widths)} hold {weights:,} weights between them, more than the "
                         f"{MAX_HIDDEN_WEIGHTS:,} a network may have (tunekit.limits.MAX_HIDDEN_WEIGHTS); use fewer or "
                         "narrower layers")
    return widths


#: hidden layer widths of an MLP: at most ``MAX_HIDDEN_LAYERS`` layers of 1 to ``MAX_LAYER_WIDTH`` units,
#: checked before any network is built
LayerWidths = Annotated[
    tuple[Annotated[int, Field(ge=1, le=MAX_LAYER_WIDTH)], ...],
    Field(max_length=MAX_HIDDEN_LAYERS), AfterValidator(_bounded_network),
]


class Settings(BaseModel):
    # allow_inf_nan=False: no setting is meaningful at inf or NaN, and either would pass ge/gt checks silently;
    # defer_build: validators are built on first use (tunekit.registry.PARAMS_CONFIG)
    model_config = ConfigDict(extra="forbid", protected_namespaces=(), allow_inf_nan=False, defer_build=True)


class EnvSettings(Settings):
    """``[env]``: how units are stepped during training."""

    num_envs: Annotated[int, Field(ge=1, description="filters stepped together on one device")] = 1
    max_steps: Annotated[int, Field(ge=1, description="steps per episode before a time-out (the paper's T)")] = 200
    step_size: Annotated[float, Field(gt=0, description="screw move at action 1.0, normalised screw units")] = 0.25
    unit_seed: Annotated[int, Field(description="seed of the unit (individual) trained on when randomize_units "
                                                "is false")] = 0
    randomize_units: Annotated[bool, Field(description="draw a new unit of the design's manufacturing spread at every "
                                                       "reset (seeds >= 2**30, a range held-out units never use); false: "
                                                       "train on unit_seed only")] = True
    invalid_actions: Annotated[
        Literal["clip", "reject"],
        Field(description="actions outside [-1, 1] or NaN: clip (NaN -> 0) and count, or raise"),
    ] = "clip"


class TrainSettings(Settings):
    """``[train]``: the training budget and bookkeeping."""

    episodes: Annotated[int | None, Field(ge=1, le=MAX_EPISODES, description="training episodes (summed over envs)")] = None
    env_steps: Annotated[int | None, Field(ge=1, le=MAX_ENV_STEPS, description="training env steps (summed over envs)")] = None
    eval_every_episodes: Annotated[int, Field(ge=1, le=MAX_EPISODES, description="test after this many training episodes")] = 4
    eval_episodes: Annotated[int, Field(ge=1, le=MAX_EVAL_EPISODES, description="test episodes at each periodic test")] = 1
    checkpoint_every_episodes: Annotated[int, Field(ge=1, le=MAX_EPISODES, description="checkpoint period, training "
                                                                                        "episodes")] = 50
    stop_at_success_rate: Annotated[
        float | None, Field(ge=0, le=1, description="stop early once a periodic test reaches this success rate")
    ] = None
    torch_threads: Annotated[
        int | None,
        Field(ge=1, description="CPU threads torch may use while training (1 avoids oversubscription on a "
                                "shared machine; none keeps torch's default)"),
    ] = 1
    record_pairs: Annotated[
        int,
        Field(ge=0, description="keep a uniform sample of this many visited (screw positions -> sweep) pairs in "
                                "pairs.h5, for the inverse model of tunekit transfer (0: none)"),
    ] = 0


class EvalSettings(Settings):
    """``[eval]``: the final evaluation protocol, the same for every agent."""

    episodes: Annotated[int, Field(ge=1, le=MAX_EVAL_EPISODES, description="test episodes from seeded random starts")] = 100
    max_steps: Annotated[int | None, Field(ge=1, description="steps per test episode; default [env].max_steps")] = None
    seed: Annotated[int, Field(description="seed of the test starts, shared by every agent")] = 12345
    units: Annotated[
        Literal["held-out", "training"],
        Field(description="test on held-out units (never trained on: drawn from their own stream, or unit_seeds "
                          "that are not training units) or on training units (the training unit, or draws from "
                          "the training spread)"),
    ] = "held-out"
    unit_seeds: Annotated[
        list[Annotated[int, Field(ge=0, lt=UNIT_SEED_LIMIT)]] | None,
        Field(min_length=1, max_length=MAX_LIST_ITEMS, description=(
            "units to test on (cycled), 1 or more seeds from 0 to 2**31 - 1; leave it out to draw num_units units "
            "as units says"))
    ] = None
    num_units: Annotated[
        int | None, Field(ge=1, le=MAX_EVAL_EPISODES, description="units drawn when unit_seeds is not given (cycled); "
                                                                   "default one per episode")
    ] = None
    num_envs: Annotated[int, Field(ge=1, description="test episodes run side by side")] = 100


HELD_OUT_LIMIT = 1 << 30  # unit seeds below it are never drawn for training (tunekit.env.seeding.HELD_OUT_LIMIT)


def held_out_problem(env: EnvSettings, evaluation: EvalSettings) -> str | None:
    """Why ``evaluation`` cannot be a held-out evaluation of a run trained with ``env``, or None."""
    if evaluation.units != "held-out" or evaluation.unit_seeds is None:
        return None
    if env.randomize_units:
        trained = [s for s in evaluation.unit_seeds if not 0 <= s < HELD_OUT_LIMIT]
        reason = (f"training draws its units from seeds {HELD_OUT_LIMIT} to {2 * HELD_OUT_LIMIT - 1} "
                  f"(env.randomize_units = true)")
    else:
        trained = [s for s in evaluation.unit_seeds if s == env.unit_seed]
        reason = f"the run trains on unit {env.unit_seed} (env.unit_seed, env.randomize_units = false)"
    if not trained:
        return None
    return (f"eval.units = 'held-out' but eval.unit_seeds {evaluation.unit_seeds} has training units {trained}: {reason}; "
            f"use held-out seeds (0 to {HELD_OUT_LIMIT - 1}, other than a fixed training unit), leave unit_seeds out "
            f"(held-out units are then drawn from a stream training never uses) or set eval.units = 'training'")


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
    study: Annotated[str | None, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$",
                                       description="study name (a folder name); default the recipe name")] = None
    heartbeat_s: Annotated[int, Field(ge=1, description="worker heartbeat period, s")] = 30
    grace_s: Annotated[int, Field(ge=2, description="a running trial without heartbeat this long is stale, s")] = 120
    max_retry: Annotated[int, Field(ge=0, description="times a stale trial is retried")] = 2


# -- [transfer]: policy transfer to a new unit (tunekit.transfer) ---------------------------------


class TargetSettings(Settings):
    """``[transfer.target]``: the new unit, built from the source's filter model.

    The target at new-unit screw positions ``z`` behaves like the base unit at ``T(z)``, with
    ``y = factors * z + shift`` and, per screw, ``T(z)_k = y_k + (+-warp) (r_k/pi) sin(pi (y_k - c_k)/r_k)``
    (``c_k``, ``r_k``: centre and half-width of the base screw range; the sign alternates from screw
    to screw). The warp is monotone for ``warp < 1`` and fixes the range's edges, so the new screw
    range is the affine preimage of the base range and every base state stays reachable.
    """

    unit_seed: Annotated[int | None, Field(description="individual of the filter model (manufacturing deviations); "
                                                       "default the source's training unit")] = None
    factors: Annotated[list[float] | None, Field(description="per-screw scale: the target at z behaves like the base at "
                                                             "factors * z (the paper: [0.5, 1.0, 1.5, 0.25])")] = None
    shift: Annotated[list[float] | None, Field(description="per-screw offset added after the scaling, base screw units")] = None
    warp: Annotated[float, Field(ge=0, lt=1, description="strength of the monotone sinusoidal warp of each screw's travel "
                                                         "(0: affine); the largest deviation is warp * r / pi screw units")] = 0.0
    noise_db: Annotated[float | None, Field(lt=0, description="VNA trace noise floor, dB (e.g. -50): complex Gaussian "
                                                              "noise of that level on every measured S-parameter")] = None

    @model_validator(mode="after")
    def _nonzero_factors(self) -> "TargetSettings":
        if self.factors is not None and any(f == 0 for f in self.factors):
            raise ValueError(f"factors {self.factors}: a factor of 0 makes its screw do nothing; use non-zero factors")
        return self


class InverseSettings(Settings):
    """``[transfer.inverse]``: the inverse model (measured curve -> old-unit screw positions)."""

    inputs: Annotated[
        Literal["s11", "s11-db", "s11-s21"],
        Field(description="what it reads: complex S11 (re, im), |S11| in dB only, or complex S11 and S21"),
    ] = "s11"
    hidden: Annotated[LayerWidths, Field(min_length=1, description="hidden layer widths of the MLP")] = (256, 256)
    components: Annotated[int | None, Field(ge=1, description="compress the inputs to this many principal "
                                                              "components first (none: raw inputs)")] = 64
    epochs: Annotated[int, Field(ge=1, description="most passes over the training pairs")] = 300
    patience: Annotated[int, Field(ge=1, description="stop after this many epochs without a better validation error")] = 30
    batch_size: Annotated[int, Field(ge=1, description="minibatch size")] = 256
    lr: Annotated[float, Field(gt=0, description="Adam learning rate")] = 1e-3
    validation_fraction: Annotated[float, Field(gt=0, lt=1, description="share of the pairs held out")] = 0.15
    max_pairs: Annotated[int | None, Field(ge=2, description="use at most this many recorded pairs (seeded subset)")] = None
    load: Annotated[str | None, Field(description="reuse a fitted inverse model (inverse_model.pt of an earlier "
                                                  "transfer run of the same source) instead of fitting")] = None


class TransferSettings(Settings):
    """``[transfer]`` settings of the procedure around the strategy (``kind`` and its parameters).

    These keys sit in the ``[transfer]`` table next to ``kind``, the way ``weight`` sits in a reward
    term's table; the other keys are the strategy's parameters.
    """

    source: Annotated[str, Field(description="run folder of the trained policy (the old unit), relative to the "
                                             "working directory")]
    pairs_file: Annotated[str | None, Field(description="the inverse model's training pairs (data-set file); "
                                                        "default <source>/pairs.h5")] = None
    pairs: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=1, description="k: random placements on the new "
                                                              "unit per mapping, one mapping per value (the paper: 50, 100, 1000)")] = [50, 100, 1000]
    budget: Annotated[int, Field(ge=1, description="most measurements allowed on the new unit for fitting one mapping "
                                                   "(and for fine-tuning)")] = 1000
    episodes: Annotated[int, Field(ge=1, description="test episodes on the new unit (the paper: 100)")] = 100
    max_steps: Annotated[int, Field(ge=1, description="steps per test episode (the paper: 50)")] = 50
    test_seed: Annotated[int, Field(description="seed of the test starts (the evaluation protocol's [eval].seed)")] = 12345
    max_move: Annotated[float | None, Field(gt=0, description="robot limit per screw and step on the new unit, new-unit "
                                                              "screw units (none: moves run as the mapping computes them)")] = None
    baselines: Annotated[
        list[Literal["none", "fine-tune", "randomized"]],
        Field(description="also evaluate: the old policy as is (none), fine-tuned for k steps on the new unit "
                          "(fine-tune), the policy of randomized_source as is (randomized)"),
    ] = ["none"]
    randomized_source: Annotated[str | None, Field(description="run folder of a policy trained with [env] "
                                                               "randomize_units = true, for the randomized baseline")] = None
    fine_tune_updates_per_step: Annotated[float | None, Field(ge=0, description="fine-tune baseline: gradient updates "
                                                                                "per new-unit step (none: the source's)")] = None
    target: TargetSettings = TargetSettings()
    inverse: InverseSettings = InverseSettings()

    @model_validator(mode="after")
    def _consistent(self) -> "TransferSettings":
        over = [k for k in self.pairs if k > self.budget]
        if over:
            raise ValueError(f"pairs {over} exceed budget = {self.budget} measurements on the new unit; lower pairs "
                             f"to at most {self.budget} or raise budget")
        if "randomized" in self.baselines and not self.randomized_source:
            raise ValueError("baselines has 'randomized', which needs randomized_source = <run folder of a policy "
                             "trained with [env] randomize_units = true>")
        return self


class DiagnosisSettings(Settings):
    """``[diagnosis]``: how ``tunekit diagnose`` explains this filter's sweeps (every key has a command-line
    flag that overrides it). A recipe for real or EM-simulated data says here what the narrowband
    model needs: the couplings beyond the design, dispersion, the band it holds in, the tolerance."""

    couplings: Annotated[list[Annotated[str, Field(pattern=r"^\s*([0-9]+|S|L)\s*-\s*([0-9]+|S|L)\s*$")]],
                         Field(max_length=MAX_LIST_ITEMS, description=(
                             "couplings to fit beyond the design's, 'i-j' (S = source, L = load), e.g. ['2-11', 'S-L']"))] = []
    dispersion: Annotated[bool, Field(description=(
        "couplings vary linearly across the band (one slope for the inter-resonator couplings, one for the port couplings)"))] = False
    cutoff_mhz: Annotated[float | None, Field(gt=0, description=(
        "waveguide cutoff: map frequency through the guide wavelength, MHz (none: lumped)"))] = None
    fit_window_mhz: Annotated[tuple[float, float] | None, Field(description=(
        "(low, high): fit and judge only these frequencies, MHz (none: the whole sweep)"))] = None
    noise_db: Annotated[float, Field(ge=0, le=10, description="trace noise of |S|, dB (0 for EM-simulated data)")] = 0.05
    noise_deg: Annotated[float, Field(ge=0, le=180, description="trace noise of the phase, degrees")] = 0.5
    floor_db: Annotated[float, Field(ge=-300, le=0, description="noise floor, dB")] = -70.0
    model_tolerance: Annotated[float, Field(ge=0, le=0.5, description=(
        "what the model may leave unexplained per point, linear |dS| (0 for sweeps of this model; a few 1e-3 "
        "for EM or real filters): the verdict then means model adequacy"))] = 0.0
    per_resonator_q: Annotated[bool, Field(description="fit one Qu per resonator")] = False
    ports: Annotated[Literal["11,21,22", "11,21", "11"], Field(description=(
        "which S-parameters to fit: all three, S11 and S21 (S22 ignored), or S11 alone"))] = "11,21,22"
    start: Annotated[Literal["design", "rational", "both"], Field(description=(
        "where the fit starts: the design, a rational (vector) fit of the sweep, or both (the better fit kept)"))] = "both"
    restarts: Annotated[int, Field(ge=0, le=64, description="random restarts of a fit that is not reliable")] = 12
    reliable_residual: Annotated[float, Field(gt=0, description=(
        "the verdict's threshold: rms residual in units of noise and model tolerance"))] = 3.0
