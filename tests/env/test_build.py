"""Building envs from recipes and component names."""

import pytest

from tunekit.env import build_env, env_from_recipe
from tunekit.errors import RecipeError, TunekitError
from tunekit.recipe import recipe_from_dict

RECIPE = {
    "seed": 3,
    "filter": {"kind": "coupling-matrix", "preset": "easy-2"},
    "observation": {"kind": "s11-db", "window": "passband"},
    "reward": {"goal": {"kind": "goal"}, "direction": {"kind": "direction", "weight": 10, "variant": "share"}},
    "env": {"num_envs": 3, "max_steps": 20},
}


def test_env_from_recipe_composes_the_weighted_terms(fresh_plugins):
    env = env_from_recipe(recipe_from_dict(RECIPE))
    assert env.num_envs == 3 and env.max_episode_length == 20 and env.seed == 3
    weight, term = env.rewards["direction"]
    assert weight == 10.0 and term.variant == "share" and term.key == "reward.direction"
    assert env.rewards["goal"][0] == 1.0
    assert env_from_recipe(recipe_from_dict(RECIPE), num_envs=5, seed=8).num_envs == 5


def test_an_unknown_reward_parameter_is_rejected_naming_its_key(fresh_plugins):
    bad = {**RECIPE, "reward": {"direction": {"kind": "direction", "weight": 10, "n_points": 50}}}
    with pytest.raises(RecipeError, match=r"reward\.direction\.n_points"):
        recipe_from_dict(bad)
    with pytest.raises(TunekitError, match=r"reward\.direction"):
        build_env(preset="easy-2", observation="s11-db", rewards={"direction": {"n_points": 50}})


def test_an_observation_window_outside_the_sweep_fails_when_the_env_is_built(fresh_plugins):
    bad = {**RECIPE, "observation": {"kind": "s11-db", "window_mhz": [600.0, 740.0]}}
    with pytest.raises(TunekitError, match=r"observation\.window_mhz = \[600\.0, 740\.0\] lies outside the sweep"):
        env_from_recipe(recipe_from_dict(bad))
