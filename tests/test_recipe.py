"""Recipes: TOML tables map onto component constructors; every problem is reported at once."""

import pytest

from tunekit.errors import RecipeError, TunekitError
from tunekit.recipe import MAX_EXTENDS, builtin_recipes_dir, load_recipe

BASE = """
name = "toy"
seed = 7

[filter]
kind = "toy-filter"
num_screws = 4

[reward.goal]
kind = "toy-goal"
weight = 1

[reward.direction]
kind = "toy-shaping"
weight = 10
scale = 2.0

[agent]
kind = "toy-agent"

[env]
max_steps = 50
"""


def problems(excinfo) -> list[str]:
    return excinfo.value.problems


def test_a_valid_recipe_maps_tables_onto_components(toy_plugins, write):
    recipe = load_recipe(write("toy.toml", BASE))
    assert (recipe.name, recipe.seed, recipe.device) == ("toy", 7, "cpu")
    toy = recipe.build("filter", device="cpu")
    assert (toy.num_screws, toy.q_unloaded) == (4, 3000.0)
    assert list(recipe.rewards) == ["goal", "direction"]
    assert recipe.rewards["direction"].weight == 10.0
    assert recipe.rewards["direction"].build().scale == 2.0
    assert recipe.env.max_steps == 50 and recipe.env.step_size == 0.25


def test_resolved_recipe_round_trips_with_defaults_filled(toy_plugins, write, tmp_path):
    recipe = load_recipe(write("toy.toml", BASE))
    resolved = write("resolved.toml", recipe.to_toml())
    again = load_recipe(resolved)
    assert again.resolved() == recipe.resolved()
    assert again.resolved()["filter"]["q_unloaded"] == 3000.0


def test_the_recipe_supplies_the_default_observation_and_rewards_resolved_like_its_own_tables(write):
    recipe = load_recipe(write("bare.toml", '[filter]\nkind = "coupling-matrix"\npreset = "easy-2"\n'))
    assert recipe.component("observation").component.name == "pca"
    assert {name: spec.weight for name, spec in recipe.rewards.items()} == {"goal": 1.0, "limit": 1.0, "direction": 10.0}
    resolved = recipe.resolved()
    assert resolved["observation"]["n_components"] == 20 and resolved["observation"]["whiten"] is True
    params = recipe.rewards["direction"].params.model_dump(mode="json")
    assert resolved["reward"]["direction"] == {"kind": "direction", "weight": 10.0,
                                               **{k: v for k, v in params.items() if v is not None}}
    dropped = load_recipe(write("one.toml", '[filter]\nkind = "coupling-matrix"\n[reward.goal]\n'))
    assert list(dropped.rewards) == ["goal"] and dropped.rewards["goal"].weight == 1.0


@pytest.mark.parametrize("weight", ["inf", "nan", "true", '"ten"'])
def test_a_reward_weight_is_checked_by_one_rule_in_a_recipe_and_in_build_rewards(write, weight):
    from tunekit.env import build_rewards

    with pytest.raises(RecipeError) as info:
        load_recipe(write("w.toml", f'[filter]\nkind = "coupling-matrix"\n[reward.goal]\nweight = {weight}\n'))
    assert problems(info)[0].startswith("reward.goal.weight (w.toml line 4): ")
    import tomllib

    value = tomllib.loads(f"v = {weight}")["v"]
    with pytest.raises(TunekitError, match="reward.goal.weight"):
        build_rewards({"goal": {"weight": value}})


def test_every_error_is_reported_at_once_with_path_and_line(toy_plugins, write):
    text = BASE.replace('kind = "toy-agent"', 'kind = "toy-agnet"').replace("num_screws = 4", 'num_screws = "four"')
    text += "\n[filtre]\nkind = 'x'\n\n[eval]\nepisodes = 0\nepisdes = 3\n"
    with pytest.raises(RecipeError) as info:
        load_recipe(write("bad.toml", text))
    found = problems(info)
    assert len(found) == 5, found
    joined = "\n".join(found)
    assert "filtre (bad.toml line" in joined and "did you mean 'filter'?" in joined
    assert "agent.kind (bad.toml line 19)" in joined and "did you mean 'toy-agent'?" in joined
    assert "filter.num_screws (bad.toml line 7)" in joined
    assert "eval.episodes" in joined and "greater than or equal to 1" in joined
    assert "eval.episdes" in joined and "did you mean 'episodes'?" in joined


def test_missing_file_and_toml_syntax_errors(toy_plugins, write, tmp_path):
    with pytest.raises(RecipeError, match="does not exist"):
        load_recipe(tmp_path / "nope.toml")
    with pytest.raises(RecipeError, match=r"line 3, column \d+"):
        load_recipe(write("syntax.toml", "seed = 1\n[filter]\nkind = \n"))


def test_unknown_kind_suggests_the_closest_installed(toy_plugins, write):
    with pytest.raises(RecipeError) as info:
        load_recipe(write("k.toml", '[filter]\nkind = "toy-filtr"\n'))
    assert "did you mean 'toy-filter'?" in problems(info)[0]
    assert "Installed: " in problems(info)[0] and "toy-filter." in problems(info)[0]


def test_missing_kind_and_wrong_top_level_types(toy_plugins, write):
    with pytest.raises(RecipeError) as info:
        load_recipe(write("k.toml", 'seed = "one"\ndevice = "gpu"\n[filter]\nnum_screws = 2\n'))
    joined = "\n".join(problems(info))
    assert "seed" in joined and "integer" in joined
    assert "device" in joined and "'cuda'" in joined
    assert "filter.kind" in joined and "missing" in joined


def test_out_of_range_values_are_errors(toy_plugins, write):
    with pytest.raises(RecipeError, match=r"filter.q_unloaded .*greater than 0"):
        load_recipe(write("q.toml", BASE.replace("num_screws = 4", "q_unloaded = -1.0")))
    with pytest.raises(RecipeError, match=r"filter.shape .*'chebyshev' or 'butterworth'"):
        load_recipe(write("s.toml", BASE.replace("num_screws = 4", 'shape = "elliptic"')))


def test_overrides_go_through_the_same_validation(toy_plugins, write):
    path = write("toy.toml", BASE)
    recipe = load_recipe(path, ["seed=3", "reward.direction.weight=2.5", "filter.shape=butterworth", "env.max_steps=9"])
    assert recipe.seed == 3 and recipe.rewards["direction"].weight == 2.5
    assert recipe.build("filter").shape == "butterworth" and recipe.env.max_steps == 9
    with pytest.raises(RecipeError) as info:
        load_recipe(path, ["agent.lr_actr=1e-3", "nosuch.key=1", "seed"])
    joined = "\n".join(problems(info))
    assert "agent.lr_actr (override 'agent.lr_actr=1e-3')" in joined and "did you mean 'lr_actor'?" in joined
    assert "nosuch" in joined and "unknown table" in joined
    assert "'seed' is not of the form dotted.key=value" in joined


def test_extends_merges_tables_and_can_drop_a_reward_term(toy_plugins, write):
    write("base.toml", BASE)
    child = write("child.toml", 'extends = "base.toml"\nname = "child"\n[reward]\ndirection = false\n[env]\nmax_steps = 20\n')
    recipe = load_recipe(child)
    assert recipe.name == "child" and list(recipe.rewards) == ["goal"]
    assert recipe.env.max_steps == 20 and recipe.build("filter").num_screws == 4


def test_extends_reports_the_child_line_of_an_error(toy_plugins, write):
    write("base.toml", BASE)
    child = write("child.toml", 'extends = "base.toml"\n\n[filter]\nq_unloaded = 0\n')
    with pytest.raises(RecipeError, match=r"filter.q_unloaded \(child.toml line 4\)"):
        load_recipe(child)


def test_extends_a_builtin_recipe_shipped_with_the_package(fresh_plugins, write):
    child = write("mine.toml", 'extends = "tunekit:agents/td3.toml"\nname = "mine"\n[env]\nmax_steps = 30\n')
    recipe = load_recipe(child)
    assert recipe.name == "mine" and recipe.component("agent").component.name == "td3" and recipe.env.max_steps == 30
    with pytest.raises(RecipeError, match="built-in recipe 'agents/td4.toml'.*tunekit:agents/td3.toml"):
        load_recipe(write("typo.toml", 'extends = "tunekit:agents/td4.toml"\n'))


def test_an_extends_cycle_is_an_error(toy_plugins, write):
    write("a.toml", 'extends = "b.toml"\n')
    write("b.toml", 'extends = "a.toml"\n')
    with pytest.raises(RecipeError, match="cycle"):
        load_recipe(write("c.toml", 'extends = "a.toml"\n'))


def test_an_extends_chain_deeper_than_the_cap_names_its_files(toy_plugins, write):
    write(f"r{MAX_EXTENDS}.toml", BASE)
    for k in range(MAX_EXTENDS):
        write(f"r{k}.toml", f'extends = "r{k + 1}.toml"\n')
    assert load_recipe(write("top.toml", 'extends = "r1.toml"\n')).name == "toy", "MAX_EXTENDS files in a row load"
    for k in range(MAX_EXTENDS, 3000):  # 3,000 deep once overflowed Python's stack
        write(f"r{k}.toml", f'extends = "r{k + 1}.toml"\n')
    with pytest.raises(RecipeError) as info:
        load_recipe(write("top.toml", 'extends = "r0.toml"\n'))
    message = str(info.value)
    assert f"more than {MAX_EXTENDS} files deep" in message and "top.toml -> " in message and "r0.toml -> " in message
    assert f"r{MAX_EXTENDS}.toml" in message and "more)" in message and len(message) < 1500


@pytest.mark.parametrize("extends", ["tunekit:/etc/passwd", "tunekit:{abs}", "tunekit:../pyproject.toml",
                                     "tunekit:agents/../../pyproject.toml"])
def test_a_builtin_extends_stays_inside_the_builtin_recipes(fresh_plugins, write, tmp_path, extends):
    outside = write("outside.toml", BASE)
    extends = extends.format(abs=outside)
    with pytest.raises(RecipeError) as info:
        load_recipe(write("mine.toml", f'extends = "{extends}"\n'))
    message = str(info.value)
    assert repr(extends) in message and "tunekit:agents/td3.toml" in message and "mine.toml" in message


def test_an_extends_with_a_nul_byte_is_a_clean_error(toy_plugins, write):
    with pytest.raises(RecipeError, match="without NUL bytes"):
        load_recipe(write("nul.toml", 'extends = "base\\u0000.toml"\n'))


def test_a_builtin_extends_through_a_link_out_of_the_recipes_folder_is_refused(toy_plugins, write, tmp_path, monkeypatch):
    shipped = tmp_path / "shipped"
    (shipped / "agents").mkdir(parents=True)
    (shipped / "agents" / "base.toml").write_text(BASE)
    (shipped / "agents" / "link.toml").symlink_to(write("outside.toml", BASE))
    monkeypatch.setattr("tunekit.recipe.builtin_recipes_dir", lambda: shipped)
    assert load_recipe(write("ok.toml", 'extends = "tunekit:agents/base.toml"\n')).name == "toy"
    with pytest.raises(RecipeError, match="'agents/link.toml', which tunekit does not ship"):
        load_recipe(write("mine.toml", 'extends = "tunekit:agents/link.toml"\n'))


def test_a_recipe_cannot_name_code(toy_plugins, write):
    with pytest.raises(RecipeError, match="unknown filter model kind 'os.system'"):
        load_recipe(write("evil.toml", '[filter]\nkind = "os.system"\n'))


def test_a_component_can_check_how_its_parameters_fit_together(toy_plugins, write, monkeypatch):
    from tests.example_plugin import ToyFilter

    def check_params(params):
        if params.shape == "butterworth" and params.num_screws > 2:
            return ["filter.num_screws: a butterworth toy has at most 2 screws", "the toy cannot be built"]
        return []

    monkeypatch.setattr(ToyFilter, "check_params", staticmethod(check_params), raising=False)
    assert load_recipe(write("ok.toml", BASE)).build("filter").num_screws == 4
    with pytest.raises(RecipeError) as info:
        load_recipe(write("bad.toml", BASE), ["filter.shape=butterworth"])
    assert problems(info) == [
        "filter.num_screws (bad.toml line 7): a butterworth toy has at most 2 screws",
        "filter (bad.toml line 5): the toy cannot be built",
    ]


def test_coupling_matrix_cross_parameter_problems_are_found_at_validation(fresh_plugins, write):
    text = '[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\nreturn_loss_db = 40\n'
    with pytest.raises(RecipeError, match=r"filter.return_loss_db \(spec.toml line 4\): the spec asks 40 dB"):
        load_recipe(write("spec.toml", text))


def test_held_out_evaluation_on_a_training_unit_is_refused_with_the_reason(toy_plugins, write):
    from tunekit.recipe import recipe_from_dict

    base = {"filter": {"kind": "coupling-matrix", "preset": "paper-4"}}
    with pytest.raises(RecipeError, match=r"eval.unit_seeds.*training units \[0\].*trains on unit 0"):
        recipe_from_dict({**base, "env": {"randomize_units": False}, "eval": {"unit_seeds": [0, 7]}})
    with pytest.raises(RecipeError, match=r"training units \[1073741829\].*seeds 1073741824 to"):
        recipe_from_dict({**base, "eval": {"unit_seeds": [7, (1 << 30) + 5]}})
    recipe_from_dict({**base, "eval": {"unit_seeds": [7]}})  # below 2**30: never a unit of training over units
    recipe_from_dict({**base, "env": {"randomize_units": False}, "eval": {"unit_seeds": [0], "units": "training"}})
