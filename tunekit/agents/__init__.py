"""Agents: learners and classical tuners that move screws."""

from tunekit.agents.base import Agent, EnvSpec
from tunekit.agents.ddpg import DDPG
from tunekit.agents.td3 import TD3
from tunekit.hookspecs import hookimpl

__all__ = ["Agent", "EnvSpec", "DDPG", "TD3"]


@hookimpl
def register_agents(register):
    register(DDPG, "ddpg")
    register(TD3, "td3")
