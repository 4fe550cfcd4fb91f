"""The agents' recipe parameters, importable without torch.

One ``ComponentParams`` model per agent (``[agent] kind = "..."`` and its keys); the agent classes
take these fields as keyword parameters (``Params``) and ``tunekit.agents`` registers each class
lazily with its model, so ``tunekit list agent`` and ``tunekit validate --no-build`` read them
without importing torch. A default lives here and nowhere else.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import Field

from tunekit.registry import ComponentParams
from tunekit.settings import LayerWidths

NoiseKind = Literal["gaussian", "ou", "paper"]
"""Exploration noise of the off-policy agents (``tunekit.agents.noise.make_noise``)."""

PositiveFloat = Annotated[float, Field(gt=0)]
UnitFloat = Annotated[float, Field(ge=0, le=1)]
PerScrew = Annotated[float, Field(ge=0)] | tuple[Annotated[float, Field(ge=0)], ...]

# Field types shared by the models below; a subclass that changes a default redeclares the field
# with the same type, so constraints and descriptions stay in this one place.
Hidden = Annotated[LayerWidths, Field(description="hidden layer widths of the actor and of each critic")]
LrActor = Annotated[PositiveFloat, Field(description="actor learning rate (Adam)")]
LrCritic = Annotated[PositiveFloat, Field(description="critic learning rate (Adam), of every critic")]

# One name per parameter across the agents: hidden_dims (the widths of each network's hidden
# layers; PPO has two networks, actor_hidden_dims and critic_hidden_dims), learning_rate (one
# network; actor_learning_rate and critic_learning_rate where there are two), normalize_observations.
OFF_POLICY_RENAMED = {"hidden": "hidden_dims", "lr_actor": "actor_learning_rate", "lr_critic": "critic_learning_rate"}
Tau = Annotated[float, Field(gt=0, le=1, description=(
    "soft target update rate, ``target <- tau * online + (1 - tau) * target``"))]
BatchSize = Annotated[int, Field(ge=1, description="minibatch size")]
LearningStarts = Annotated[int, Field(ge=0, description="transitions stored before the first update")]
NoiseSigma = Annotated[PerScrew, Field(description=(
    "exploration noise scale at epsilon = 1, as a fraction of each screw's half action range; one value "
    "or one per screw"))]
ExploreFrames = Annotated[int, Field(ge=0, description=(
    "frames (transitions) over which epsilon anneals from epsilon_start to epsilon_end (0: constant "
    "epsilon_end)"))]
EpsilonEnd = Annotated[UnitFloat, Field(description="epsilon after ``explore_frames``")]


class OffPolicyParams(ComponentParams):
    """Parameters of an off-policy deterministic actor-critic; the defaults are the DDPG paper's."""

    renamed: ClassVar[dict[str, str]] = OFF_POLICY_RENAMED

    hidden_dims: Hidden = (300, 600)
    activation: str = Field("relu", description="activation of the hidden layers")
    actor_learning_rate: LrActor = 1e-4
    critic_learning_rate: LrCritic = 1e-3
    gamma: UnitFloat = Field(0.9, description="discount factor")
    tau: Tau = 0.001
    buffer_size: Annotated[int, Field(ge=1)] = Field(100_000, description="replay capacity, transitions")
    batch_size: BatchSize = 32
    learning_starts: LearningStarts = 32
    updates_per_step: Annotated[float, Field(ge=0, le=1000)] = Field(1.0, description=(
        "gradient updates per stored transition (update-to-data ratio); with ``num_envs`` envs a vector "
        "step runs ``updates_per_step * num_envs`` updates"))
    noise: NoiseKind = Field("gaussian", description=(
        "exploration noise: ``gaussian``, Ornstein-Uhlenbeck (``ou``), or ``paper``, the Keras DDPG code's "
        "``theta * (mu - u) + sigma * N(0, 1)`` drawn from the actor's current action ``u`` (see "
        "``tunekit.agents.noise.PaperNoise``)"))
    noise_sigma: NoiseSigma = 0.3
    ou_theta: Annotated[float, Field(ge=0)] = Field(0.15, description="mean reversion of the OU noise")
    paper_theta: PerScrew = Field(0.6, description=(
        "the ``paper`` noise's pull toward ``paper_mu``, one value or one per screw (the Keras code's "
        "steering, a symmetric tanh action like a screw's: 0.6)"))
    paper_mu: float | tuple[float, ...] = Field(0.0, description=(
        "the action the ``paper`` noise pulls toward, actor units, one value or one per screw (the Keras "
        "code's steering: 0)"))
    explore_frames: ExploreFrames = 100_000
    epsilon_start: UnitFloat = Field(1.0, description="epsilon at the first frame")
    epsilon_end: EpsilonEnd = 0.0
    random_frames: Annotated[int, Field(ge=0)] = Field(0, description=(
        "frames at the start whose actions are uniform random (0: none)"))
    normalize_observations: bool = Field(False, description="feed the networks running-normalised features")
    max_grad_norm: PositiveFloat | None = Field(None, description="clip gradient norms to this (None: no clipping)")
    output_init_scale: PositiveFloat | None = Field(None, description=(
        "draw the actor's output-layer weights from ``N(0, scale^2)`` with a zero bias (the Keras code: "
        "1e-4); None keeps PyTorch's default initialisation"))


class DDPGParams(OffPolicyParams):
    """DDPG's parameters: the off-policy ones, with the paper's defaults (section 4.1, Table A1)."""


class TD3Params(OffPolicyParams):
    """TD3's parameters: the off-policy ones (the defaults of Fujimoto et al.'s code) plus its three."""

    hidden_dims: Hidden = (256, 256)
    actor_learning_rate: LrActor = 3e-4
    critic_learning_rate: LrCritic = 3e-4
    tau: Tau = 0.005
    batch_size: BatchSize = 256
    learning_starts: LearningStarts = 256
    noise_sigma: NoiseSigma = 0.2
    explore_frames: ExploreFrames = 0
    epsilon_end: EpsilonEnd = 1.0
    policy_delay: Annotated[int, Field(ge=1)] = Field(2, description="critic updates per actor (and target) update")
    target_noise: Annotated[float, Field(ge=0)] = Field(0.2, description=(
        "std of the target policy smoothing noise, fraction of the half action range"))
    target_noise_clip: Annotated[float, Field(ge=0)] = Field(0.5, description="the smoothing noise is clipped to +- this")


class DQNParams(ComponentParams):
    """DQN's parameters: the discrete move set, the Q network and its training."""

    action_set: Annotated[Literal["single-screw", "grid"], Field(description=(
        "``single-screw`` (no-op or one screw by +-move: 2m+1 actions per magnitude) or ``grid`` (every screw by "
        "one of {0, +-moves} at once)"))] = "single-screw"
    moves: Annotated[list[Annotated[float, Field(gt=0, le=1)]], Field(min_length=1, description=(
        "move magnitudes in action units (1.0 = one full step_size), each in (0, 1]"))] = [1.0]
    renamed: ClassVar[dict[str, str]] = {"hidden": "hidden_dims"}

    hidden_dims: Annotated[LayerWidths, Field(description="widths of the Q network's hidden layers")] = (128, 128)
    activation: Annotated[str, Field(description="activation of the hidden layers")] = "relu"
    learning_rate: Annotated[float, Field(gt=0, description="Adam learning rate")] = 5e-4
    gamma: Annotated[float, Field(ge=0, lt=1, description="discount factor")] = 0.95
    buffer_size: Annotated[int, Field(ge=1, description="replay capacity, transitions")] = 100_000
    batch_size: Annotated[int, Field(ge=1, description="transitions per gradient update")] = 256
    learning_starts: Annotated[int, Field(ge=0, description=(
        "transitions collected before the first update"))] = 1_000
    updates_per_step: Annotated[float, Field(ge=0, description=(
        "gradient updates per stored transition (update-to-data ratio; fractions carry over)"))] = 0.25
    tau: Annotated[float, Field(gt=0, le=1, description=(
        "Polyak factor of the target network after every update (1.0 = hard copy)"))] = 0.005
    epsilon_start: Annotated[float, Field(ge=0, le=1, description="exploration rate at frame 0")] = 1.0
    epsilon_end: Annotated[float, Field(ge=0, le=1, description=(
        "exploration rate after ``explore_frames``"))] = 0.05
    explore_frames: Annotated[int, Field(ge=0, description=(
        "frames (transitions, summed over envs) over which epsilon anneals"))] = 20_000
    double: Annotated[bool, Field(description=(
        "double DQN (online net selects, target net evaluates); False for vanilla DQN"))] = True
    max_grad_norm: Annotated[float, Field(gt=0, description="gradient norm clip")] = 10.0
    normalize_observations: Annotated[bool, Field(description=(
        "scale features by running mean and variance"))] = True


class PPOParams(ComponentParams):
    """PPO's parameters, which become rsl-rl-lib's train config."""

    renamed: ClassVar[dict[str, str]] = {"obs_normalization": "normalize_observations"}

    num_steps_per_env: Annotated[int, Field(ge=1, description=(
        "rollout length per env and iteration (batch = num_envs x this)"))] = 16
    learning_rate: Annotated[float, Field(gt=0, description=(
        "Adam learning rate (start value with the adaptive schedule)"))] = 1e-3
    schedule: Annotated[Literal["adaptive", "fixed"], Field(description=(
        "``adaptive`` (learning rate follows the KL divergence) or ``fixed``"))] = "adaptive"
    desired_kl: Annotated[float, Field(gt=0, description="target KL divergence of the adaptive schedule")] = 0.01
    entropy_coef: Annotated[float, Field(ge=0, description="weight of the entropy bonus")] = 0.005
    clip_param: Annotated[float, Field(gt=0, description="PPO ratio clip (also the value clip)")] = 0.2
    num_learning_epochs: Annotated[int, Field(ge=1, description="passes over each rollout")] = 5
    num_mini_batches: Annotated[int, Field(ge=1, description="mini-batches per pass")] = 4
    gamma: Annotated[float, Field(ge=0, le=1, description="discount factor")] = 0.95
    lam: Annotated[float, Field(ge=0, le=1, description="GAE lambda")] = 0.95
    value_loss_coef: Annotated[float, Field(ge=0, description="weight of the value loss")] = 1.0
    max_grad_norm: Annotated[float, Field(gt=0, description="gradient norm clip")] = 1.0
    actor_hidden_dims: Annotated[LayerWidths, Field(description="widths of the actor's hidden layers")] = (128, 128)
    critic_hidden_dims: Annotated[LayerWidths, Field(description="widths of the critic's hidden layers")] = (128, 128)
    activation: Annotated[str, Field(description=(
        "activation of both networks (rsl-rl names: elu, relu, tanh, ...)"))] = "elu"
    init_noise_std: Annotated[float, Field(gt=0, description=(
        "initial standard deviation of the Gaussian policy, action units"))] = 0.5
    normalize_observations: Annotated[bool, Field(description=(
        "normalise observations by running statistics (rsl-rl's)"))] = True
    save_interval: Annotated[int, Field(ge=1, description=(
        "iterations between rsl-rl's own model files in the log folder"))] = 100


class DAggerParams(ComponentParams):
    """DAgger's parameters: the student network, its training and the teacher's share of the moves."""

    renamed: ClassVar[dict[str, str]] = {"obs_normalization": "normalize_observations"}

    hidden_dims: Annotated[LayerWidths, Field(description="widths of the student's hidden layers")] = (512, 256)
    activation: Annotated[str, Field(description="activation after each hidden layer (relu, elu, tanh, ...)")] = "elu"
    learning_rate: Annotated[float, Field(gt=0, description="Adam learning rate")] = 1e-3
    weight_decay: Annotated[float, Field(ge=0, description="Adam's L2 penalty")] = 0.0
    batch_size: Annotated[int, Field(ge=1, description="states per gradient step")] = 512
    updates_per_step: Annotated[int, Field(ge=1, le=64, description="gradient steps after each vector env step")] = 1
    replay_size: Annotated[int, Field(ge=1, description=(
        "labelled states kept (the most recent; each is one observation and one move)"))] = 50_000
    learning_starts: Annotated[int, Field(ge=1, description=(
        "labelled states collected before the first gradient step"))] = 2048
    beta_start: Annotated[float, Field(ge=0, le=1, description=(
        "probability that the teacher's move is made, at the start of training"))] = 1.0
    beta_end: Annotated[float, Field(ge=0, le=1, description="the same, after ``beta_decay_env_steps``")] = 0.0
    beta_decay_env_steps: Annotated[int, Field(ge=0, description=(
        "env steps over which beta falls linearly from start to end"))] = 100_000
    loss: Annotated[Literal["mse", "huber"], Field(description=(
        "``mse`` or ``huber`` (delta 0.1 action units) against the teacher's move"))] = "mse"
    normalize_observations: Annotated[bool, Field(description=(
        "normalise the observation by running statistics of the collected states"))] = True


Objective = Annotated[Literal["soft-worst", "worst"], Field(description=(
    "what is maximised: ``worst`` in-band margin (``margin_db``), or ``soft-worst``, its log-sum-exp "
    "smoothing over the passband (needs the env's passband; falls back to worst)"))]
TemperatureDb = Annotated[float, Field(gt=0, description="log-sum-exp temperature of ``soft-worst``, dB")]


class CoordinateSearchParams(ComponentParams):
    """Coordinate search's parameters: probe sizes, their growth and shrinking, the objective."""

    initial_move: Annotated[float, Field(gt=0, description=(
        "first probe of every screw, action units (1.0 = one full step_size)"))] = 1.0
    max_move: Annotated[float, Field(gt=0, description=(
        "largest probe, action units; above 1.0 a probe takes several steps"))] = 1.0
    expand: Annotated[float, Field(ge=1.0, description=(
        "factor on ``h_k`` after a probe that improved the margin"))] = 1.5
    shrink: Annotated[float, Field(gt=0, lt=1, description=(
        "factor on ``h_k`` when a screw's visit ends (both ways failed or a run ended)"))] = 0.5
    min_move: Annotated[float, Field(gt=0, description=(
        "probes below this, action units, are not worth a measurement"))] = 0.05
    objective: Objective = "soft-worst"
    temperature_db: TemperatureDb = 1.0


class RandomSearchParams(ComponentParams):
    """Random search's parameters."""

    mode: Annotated[Literal["walk", "keep-best"], Field(description="``walk`` or ``keep-best``")] = "keep-best"
    radius: Annotated[float, Field(gt=0, description=(
        "largest probe per screw, action units (``keep-best``)"))] = 0.5
    objective: Objective = "soft-worst"
    temperature_db: TemperatureDb = 1.0


class ModelTunerParams(ComponentParams):
    """The model tuner's parameters: the extraction's noise model and the Jacobian step."""

    gain: Annotated[float, Field(gt=0, le=2, description=(
        "fraction of the computed move applied (1.0: all of it, travelled at one action per step)"))] = 1.0
    broyden: Annotated[bool, Field(description=(
        "update the Jacobian after each move from the extracted change (aggressive space mapping)"))] = True
    noise_db: Annotated[float, Field(gt=0, description=(
        "trace noise of |S| the extraction judges its residual against, dB"))] = 0.05
    noise_deg: Annotated[float, Field(gt=0, description="trace noise of the phase, degrees")] = 0.5
    fit_phase: Annotated[bool, Field(description=(
        "fit port phase loading (off when the sweep is known to be de-embedded)"))] = True
    iterations: Annotated[int, Field(ge=1, le=1000, description="LM iterations per stage of each extraction")] = 40
    dispersion: Annotated[bool, Field(description=(
        "extract with the couplings' slopes across the band (filters whose couplings disperse: combline, waveguide)"))] = False
    rational_start: Annotated[bool, Field(description=(
        "fit a sweep the warm-started extraction does not explain again from a rational fit of the sweep, "
        "keeping the smaller residual (a tuner that lost the basin finds it again)"))] = True
    restarts: Annotated[int, Field(ge=0, le=64, description=(
        "random restarts of a warm-started fit that is not reliable, before the rational refit (0: the rational "
        "refit alone, about 2x faster per step where no fit is reliable, e.g. a physics the model does not cover)"))] = 12
    jacobian_units: Annotated[int, Field(ge=1, le=4096, description=(
        "seeded units the starting Jacobian is averaged over"))] = 32
