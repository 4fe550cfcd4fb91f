"""Every agent names the same parameter the same way, and an old name is answered with the new one."""

import pytest

from tunekit.agents import params as agent_params
from tunekit.errors import RecipeError, TunekitError
from tunekit.plugins import get_plugins
from tunekit.recipe import load_recipe

AGENTS = ["ddpg", "td3", "dqn", "ppo", "dagger"]
OLD_NAMES = {"hidden", "lr_actor", "lr_critic", "obs_normalization"}


def fields(kind: str) -> set[str]:
    return set(get_plugins().registry("agent").get(kind).params.model_fields)


@pytest.mark.parametrize("kind", AGENTS)
def test_the_learners_share_one_name_for_network_widths_learning_rates_and_normalisation(kind):
    names = fields(kind)
    assert not names & OLD_NAMES
    assert {"hidden_dims"} <= names or {"actor_hidden_dims", "critic_hidden_dims"} <= names
    assert "normalize_observations" in names
    assert any(name.endswith("learning_rate") for name in names)


def test_the_two_network_agents_name_each_learning_rate_after_its_network():
    assert {"actor_learning_rate", "critic_learning_rate"} <= fields("td3") and "learning_rate" not in fields("td3")
    assert "learning_rate" in fields("dqn") and "learning_rate" in fields("dagger") and "learning_rate" in fields("ppo")


RECIPE = '[filter]\nkind = "coupling-matrix"\npreset = "easy-2"\n[agent]\nkind = "td3"\n'


@pytest.mark.parametrize("old, new", [("hidden = [8]", "agent.hidden_dims"), ("lr_actor = 1e-3", "agent.actor_learning_rate"),
                                      ("lr_critic = 1e-3", "agent.critic_learning_rate")])
def test_a_recipe_with_an_old_key_is_refused_naming_the_new_one(tmp_path, old, new):
    path = tmp_path / "r.toml"
    path.write_text(RECIPE + old + "\n")
    with pytest.raises(RecipeError) as info:
        load_recipe(path)
    assert f"renamed: write {new}" in str(info.value) and "r.toml line 6" in str(info.value)


def test_an_override_with_an_old_key_is_refused_naming_the_new_one(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text(RECIPE.replace('"td3"', '"dagger"'))
    with pytest.raises(RecipeError, match=r"renamed: write agent\.normalize_observations"):
        load_recipe(path, ["agent.obs_normalization=false"])


def test_a_run_folders_saved_recipe_is_read_under_the_new_names(tmp_path):
    path = tmp_path / "recipe.toml"
    path.write_text(RECIPE + "hidden = [8, 4]\nlr_actor = 2e-4\nlr_critic = 3e-3\n")
    agent = load_recipe(path, saved=True).component("agent").params
    assert agent.hidden_dims == (8, 4) and agent.actor_learning_rate == 2e-4 and agent.critic_learning_rate == 3e-3


def test_an_agent_built_in_python_with_an_old_keyword_names_the_new_one():
    from tunekit.agents import TD3

    with pytest.raises(TunekitError, match=r"agent\.hidden: renamed: write agent\.hidden_dims"):
        TD3(hidden=(8,))


def test_every_rename_points_at_a_field_that_exists():
    for model in (agent_params.DDPGParams, agent_params.TD3Params, agent_params.DQNParams, agent_params.PPOParams,
                  agent_params.DAggerParams):
        assert set(model.renamed.values()) <= set(model.model_fields) and not set(model.renamed) & set(model.model_fields)
