"""The reward terms' recipe parameters, importable without torch.

One ``ComponentParams`` model per reward term (``[reward.<name>] kind = "..."`` and its keys,
``weight`` aside); the term classes take these fields as keyword parameters (``Params``) and
``tunekit.rewards`` registers each class lazily with its model, so ``tunekit list reward``,
``tunekit schema`` and ``tunekit validate --no-build`` read them without importing torch. A default
lives here and nowhere else.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from tunekit.observations.params import WindowName
from tunekit.registry import ComponentParams

Variant = Literal["weighted", "share", "cosine", "projection"]
"""How ``direction`` scores each point's move (``tunekit.rewards.direction.Direction``)."""
Core = Literal["dip", "window"]
"""Which part of the curve ``direction`` compares: the span around its dip, or a fixed window."""


class GoalParams(ComponentParams):
    """Parameters of ``goal`` (``tunekit.rewards.terms.Goal``)."""

    target: float = Field(10.0, description="reward for reaching the spec (the paper: +10)")
    penalty: float = Field(-0.01, description="reward for every move that does not (the paper: -0.01, a cost per step)")


class LimitParams(ComponentParams):
    """Parameters of ``limit`` (``tunekit.rewards.terms.Limit``)."""

    penalty: float = Field(-0.1, description="total reward when every screw hits a limit (the paper: -0.1)")


class DistanceParams(ComponentParams):
    """Parameters of ``distance`` (``tunekit.rewards.terms.Distance``)."""

    improved: float = Field(1.0, description="reward when delta decreased (the paper: 1)")
    otherwise: float = Field(0.0, description="reward when it did not (the paper: 0)")


class ReturnLossShapingParams(ComponentParams):
    """Parameters of ``return-loss-shaping`` (``tunekit.rewards.terms.ReturnLossShaping``)."""

    gamma: float = Field(0.9, description="the agent's discount factor (the paper's DDPG: 0.9)")
    scale_db: float | None = Field(None, description=(
        "dB per unit of potential; default the spec's return loss, so phi lies in [-1, 0] for passive filters"))


class DirectionParams(ComponentParams):
    """Parameters of ``direction`` (``tunekit.rewards.direction.Direction``)."""

    variant: Variant = Field("weighted", description=(
        "``weighted`` (the paper's formula as we read it), ``share`` (its exact form, no reward for going back "
        "and forth), ``cosine`` or ``projection``"))
    num_points: int = Field(50, description="points each curve is resampled to (the paper's n)")
    core: Core = Field("dip", description=(
        "``dip`` (the core follows the curve's dip) or ``window`` (a fixed frequency window)"))
    core_depth: float = Field(0.5, description=(
        "for the dip core, the level that bounds it as a fraction of the curve's depth below its maximum (0.5: "
        "half way between the curve's highest and lowest point)"))
    window: WindowName | None = Field(None, description=(
        "search window (dip core) or the core itself (window core): ``full`` or ``passband``; default full for "
        "the dip core, passband for the window core"))
    window_mhz: tuple[float, float] | None = Field(None, description=(
        "``[start, stop]`` window in MHz instead, inside the sweep"))
    window_fraction: tuple[float, float] | None = Field(None, description=(
        "``[start, stop]`` window as fractions of the sweep span instead"))
    db_per_mhz: float | None = Field(None, description=(
        "axis scaling, how many dB one MHz of horizontal movement counts as; default the spec's return loss "
        "divided by the passband width"))
    clip: bool = Field(True, description="clip each point's share to [-1, 1] (weighted variant only)")
