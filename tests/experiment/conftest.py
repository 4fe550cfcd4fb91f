"""Small seeded training recipes on the easy preset, for the training-loop tests."""

import copy

from tunekit.recipe import recipe_from_dict

TINY = {
    "name": "tiny",
    "seed": 3,
    "filter": {"kind": "coupling-matrix", "preset": "easy-2"},
    "observation": {"kind": "pca", "n_components": 8, "num_samples": 200},
    "reward": {
        "goal": {"kind": "goal", "weight": 1.0},
        "limit": {"kind": "limit", "weight": 1.0},
        "direction": {"kind": "direction", "weight": 10.0},
    },
    "agent": {"kind": "td3", "hidden_dims": [32, 32], "batch_size": 32, "learning_starts": 32, "updates_per_step": 0.25},
    "env": {"num_envs": 4, "max_steps": 30},
    "train": {"env_steps": 480, "eval_every_episodes": 4, "eval_episodes": 4, "checkpoint_every_episodes": 4},
    "eval": {"episodes": 8},
}


def tiny(observation=None, **changes):
    """The tiny recipe with dotted changes: ``tiny(**{"agent.kind": "ddpg"})``; ``observation``
    replaces the whole ``[observation]`` table."""
    data = copy.deepcopy(TINY)
    if observation is not None:
        data["observation"] = dict(observation)
    overrides = [f"{key}={_toml(value)}" for key, value in changes.items()]
    return recipe_from_dict(data, overrides)


def _toml(value):
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)
