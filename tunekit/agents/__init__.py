"""Agents: learners and classical tuners that move screws.

The classes are registered by ``"module:Class"`` path with their parameter models
(``tunekit.agents.params``, no torch), and the names below are imported on first use: importing
the package (the plugin manager does) and reading the registry import no torch.
"""

import importlib

from tunekit.hookspecs import hookimpl

_EXPORTS = {
    "Agent": "tunekit.agents.base", "EnvInfo": "tunekit.agents.base",
    "DDPG": "tunekit.agents.ddpg", "TD3": "tunekit.agents.td3", "DQN": "tunekit.agents.dqn", "PPO": "tunekit.agents.ppo",
    "CoordinateSearch": "tunekit.agents.classical", "RandomSearch": "tunekit.agents.classical",
    "ModelTuner": "tunekit.agents.model_tuner", "DAgger": "tunekit.agents.dagger",
}
__all__ = ["Agent", "EnvInfo", "DDPG", "TD3", "DQN", "PPO", "CoordinateSearch", "RandomSearch", "ModelTuner",
           "DAgger"]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'tunekit.agents' has no attribute {name!r}")


@hookimpl
def register_agents(register):
    register("tunekit.agents.ddpg:DDPG", "ddpg", params="tunekit.agents.params:DDPGParams")
    register("tunekit.agents.td3:TD3", "td3", params="tunekit.agents.params:TD3Params")
    register("tunekit.agents.dqn:DQN", "dqn", params="tunekit.agents.params:DQNParams")
    register("tunekit.agents.ppo:PPO", "ppo", params="tunekit.agents.params:PPOParams")
    register("tunekit.agents.classical:CoordinateSearch", "coordinate-search", params="tunekit.agents.params:CoordinateSearchParams")
    register("tunekit.agents.classical:RandomSearch", "random-search", params="tunekit.agents.params:RandomSearchParams")
    register("tunekit.agents.model_tuner:ModelTuner", "model-tuner", params="tunekit.agents.params:ModelTunerParams")
    register("tunekit.agents.dagger:DAgger", "dagger", params="tunekit.agents.params:DAggerParams")
