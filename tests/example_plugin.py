"""A small plugin the foundation tests register by hand, the way a third-party plugin would."""

from typing import Annotated, Literal

from pydantic import Field

from tunekit import hookimpl
from tunekit.registry import ComponentParams, validate_params


class ToyFilter:
    """A toy filter used to exercise recipes (its parameters declared in the signature)."""

    def __init__(self, num_screws: Annotated[int, Field(description="number of tuning screws")] = 4,
                 q_unloaded: Annotated[float, Field(gt=0, description="unloaded quality factor, > 0")] = 3000.0,
                 shape: Annotated[Literal["chebyshev", "butterworth"], Field(description="response shape")] = "chebyshev",
                 device: str = "cpu"):
        self.num_screws, self.q_unloaded, self.shape, self.device = num_screws, q_unloaded, shape, device


class ToyTerm:
    """A toy reward term."""

    def __init__(self, scale: Annotated[float, Field(description="multiplier")] = 1.0):
        self.scale = scale


class ToyAgentParams(ComponentParams):
    lr_actor: Annotated[float, Field(gt=0)] = Field(1e-4, description="actor learning rate")


class ToyAgent:
    """A toy agent (its parameters declared as a params model)."""

    Params = ToyAgentParams

    def __init__(self, **params):
        self.lr_actor = validate_params(self.Params, params, "agent").lr_actor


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
