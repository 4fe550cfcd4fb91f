"""Agents: learners and classical tuners that move screws.

The classes are registered by ``"module:Class"`` path with their parameter models
(``tunekit.agents.params``, no torch), and the names below are imported on first use: importing
the package (the plugin manager does) and reading the registry import no torch.
"""

import importlib

from tunekit.agents import params as _params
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
    register("tunekit.agents.ddpg:DDPG", "ddpg", params=_params.DDPGParams)
    register("tunekit.agents.td3:TD3", "td3", params=_params.TD3Params)
    register("tunekit.agents.dqn:DQN", "dqn", params=_params.DQNParams)
    register("tunekit.agents.ppo:PPO", "ppo", params=_params.PPOParams)
    register("tunekit.agents.classical:CoordinateSearch", "coordinate-search", params=_params.CoordinateSearchParams)
    register("tunekit.agents.classical:RandomSearch", "random-search", params=_params.RandomSearchParams)
    register("tunekit.agents.model_tuner:ModelTuner", "model-tuner", params=_params.ModelTunerParams)
    register("tunekit.agents.dagger:DAgger", "dagger", params=_params.DAggerParams)
