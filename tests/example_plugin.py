"""A small plugin the foundation tests register by hand, the way a third-party plugin would."""

from typing import Annotated, Literal

from pydantic import Field

from tunekit import hookimpl


class ToyFilter:
    """A toy filter used to exercise recipes.

    Args:
        num_screws: number of tuning screws.
        q_unloaded: unloaded quality factor, > 0.
        shape: response shape.
    """

    def __init__(self, num_screws: int = 4, q_unloaded: Annotated[float, Field(gt=0)] = 3000.0,
                 shape: Literal["chebyshev", "butterworth"] = "chebyshev", device: str = "cpu"):
        self.num_screws, self.q_unloaded, self.shape, self.device = num_screws, q_unloaded, shape, device


class ToyTerm:
    """A toy reward term.

    Args:
        scale: multiplier.
    """

    def __init__(self, scale: float = 1.0):
        self.scale = scale


class ToyAgent:
    """A toy agent.

    Args:
        lr_actor: actor learning rate.
    """

    def __init__(self, lr_actor: Annotated[float, Field(gt=0)] = 1e-4):
        self.lr_actor = lr_actor


@hookimpl
def register_filter_models(register):
    register(ToyFilter, "toy-filter")


@hookimpl
def register_reward_terms(register):
    register(ToyTerm, "toy-goal")
    register(ToyTerm, "toy-shaping")


@hookimpl
def register_agents(register):
    register(ToyAgent, "toy-agent")
