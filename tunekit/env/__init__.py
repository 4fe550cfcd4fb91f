"""The tuning environment: filter model + observation + reward, batched over units.

Importing this package registers the gymnasium ids (``tunekit/CouplingMatrix-v0``).
"""

from tunekit.env.build import PAPER_REWARDS, build_env, build_rewards, env_from_recipe, env_info_of
from tunekit.env.gym import TuningGymEnv, TuningVectorEnv, register_envs
from tunekit.env.tuning_env import TuningEnv

register_envs()

__all__ = [
    "PAPER_REWARDS",
    "TuningEnv",
    "TuningGymEnv",
    "TuningVectorEnv",
    "build_env",
    "build_rewards",
    "env_from_recipe",
    "env_info_of",
    "register_envs",
]
