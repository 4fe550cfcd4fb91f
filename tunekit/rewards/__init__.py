"""Reward terms: how an expert judges a screw move."""

from tunekit.hookspecs import hookimpl
from tunekit.rewards.base import RewardTerm, Transition, passband_index, worst_return_loss_db
from tunekit.rewards.direction import Direction
from tunekit.rewards.terms import Distance, Goal, Limit, ReturnLossShaping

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


@hookimpl
def register_reward_terms(register):
    register(Goal, "goal")
    register(Limit, "limit")
    register(Direction, "direction")
    register(Distance, "distance")
    register(ReturnLossShaping, "return-loss-shaping")
