"""Agents: learners and classical tuners that move screws."""

from tunekit.agents.base import Agent, EnvInfo, EnvSpec
from tunekit.agents.classical import CoordinateSearch, RandomSearch
from tunekit.agents.dagger import DAgger
from tunekit.agents.ddpg import DDPG
from tunekit.agents.dqn import DQN
from tunekit.agents.model_tuner import ModelTuner
from tunekit.agents.ppo import PPO
from tunekit.agents.td3 import TD3
from tunekit.hookspecs import hookimpl

__all__ = ["Agent", "EnvInfo", "EnvSpec", "DDPG", "TD3", "DQN", "PPO", "CoordinateSearch", "RandomSearch", "ModelTuner",
           "DAgger"]


@hookimpl
def register_agents(register):
    register(DDPG, "ddpg")
    register(TD3, "td3")
    register(DQN, "dqn")
    register(PPO, "ppo")
    register(CoordinateSearch, "coordinate-search")
    register(RandomSearch, "random-search")
    register(ModelTuner, "model-tuner")
    register(DAgger, "dagger")
