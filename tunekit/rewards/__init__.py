"""Reward terms: how an expert judges a screw move.

The classes are registered by ``"module:Class"`` path with their parameter models
(``tunekit.rewards.params``, no torch), and the names below are imported on first use: importing
the package (the plugin manager does) and reading the registry import no torch.
"""

import importlib

from tunekit.hookspecs import hookimpl

_EXPORTS = {"RewardTerm": "tunekit.rewards.base", "Transition": "tunekit.rewards.base",
            "passband_index": "tunekit.rewards.base", "worst_return_loss_db": "tunekit.rewards.base",
            "Direction": "tunekit.rewards.direction", "Distance": "tunekit.rewards.terms", "Goal": "tunekit.rewards.terms",
            "Limit": "tunekit.rewards.terms", "ReturnLossShaping": "tunekit.rewards.terms"}
__all__ = [
    "Direction",
    "Distance",
    "Goal",
    "Limit",
    "ReturnLossShaping",
    "RewardTerm",
    "Transition",
    "passband_index",
    "worst_return_loss_db",
]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'tunekit.rewards' has no attribute {name!r}")


@hookimpl
def register_reward_terms(register):
    register("tunekit.rewards.terms:Goal", "goal", params="tunekit.rewards.params:GoalParams")
    register("tunekit.rewards.terms:Limit", "limit", params="tunekit.rewards.params:LimitParams")
    register("tunekit.rewards.direction:Direction", "direction", params="tunekit.rewards.params:DirectionParams")
    register("tunekit.rewards.terms:Distance", "distance", params="tunekit.rewards.params:DistanceParams")
    register("tunekit.rewards.terms:ReturnLossShaping", "return-loss-shaping", params="tunekit.rewards.params:ReturnLossShapingParams")
