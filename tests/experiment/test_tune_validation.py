"""[tune] tables are checked before any trial runs: every searched key names a recipe field."""

import optuna
import pytest

from tunekit.errors import RecipeError, TunekitError
from tunekit.procedures import tune as tuning
from tunekit.settings import TuneSettings
from tunekit.recipe import load_recipe

RECIPE = """
seed = 1
[filter]
kind = "coupling-matrix"
preset = "easy-2"

[reward.goal]
kind = "goal"

[reward.direction]
kind = "direction"
weight = 10

[tune]
trials = 2
[[tune.objectives]]
metric = "eval.success_rate"
direction = "maximize"
[tune.space]
"reward.direction.weight" = { low = 0.1, high = 100, log = true }
"env.step_size" = { low = 0.1, high = 0.5 }
"train.eval_every_episodes" = { low = 2, high = 8 }
"""


def test_a_valid_space_resolves_every_key(fresh_plugins, write):
    recipe = load_recipe(write("t.toml", RECIPE))
    space = recipe.settings["tune"].space
    assert space["reward.direction.weight"].log and space["train.eval_every_episodes"].type == "int"


@pytest.mark.parametrize(
    "line, expected",
    [
        ('"reward.direction.wieght" = { low = 1, high = 2 }', "did you mean 'weight'?"),
        ('"reward.shaping.weight" = { low = 1, high = 2 }', "unknown reward term 'shaping'"),
        ('"agent.actor_learning_rate" = { low = 1e-5, high = 1e-3 }', "no [agent] table"),
        ('"env.step_sise" = { low = 0.1, high = 0.2 }', "did you mean 'step_size'?"),
        ('"reward.goal.weight" = { low = 5, high = 1 }', "low (5) is greater than high (1)"),
        ('"reward.goal.weight" = { low = 0, high = 1, log = true }', "log range needs low > 0"),
        ('"filter.q_unloaded" = { choices = [] }', "choices must not be empty"),
    ],
)
def test_bad_search_spaces_are_reported_with_their_key(fresh_plugins, write, line, expected):
    with pytest.raises(RecipeError) as info:
        load_recipe(write("t.toml", RECIPE + line + "\n"))
    assert expected in str(info.value)


def test_an_unreachable_storage_is_a_clear_error(fresh_plugins, write):
    settings = load_recipe(write("t.toml", RECIPE)).settings["tune"]
    setup = tuning.StudySetup("t.toml", [], "studies/x", "postgresql+psycopg2://u:secret@127.0.0.1:1/db", "x", 2)
    with pytest.raises(TunekitError) as info:
        tuning.open_study(setup, settings)
    assert "cannot open the study storage" in str(info.value) and "secret" not in str(info.value)


def test_a_study_that_exists_with_other_directions_is_refused(fresh_plugins, write, tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    optuna.create_study(storage=url, study_name="weights", direction="minimize")
    settings = load_recipe(write("t.toml", RECIPE)).settings["tune"]
    setup = tuning.StudySetup("t.toml", [], str(tmp_path), url, "weights", 2)
    with pytest.raises(TunekitError, match=r"already exists .* directions \['minimize'\].*\['maximize'\]"):
        tuning.open_study(setup, settings)


def test_summary_values_are_found_in_nested_and_flat_summaries():
    assert tuning.summary_value({"eval": {"success_rate": 0.5}}, "eval.success_rate") == 0.5
    assert tuning.summary_value({"eval.success_rate": 0.25}, "eval.success_rate") == 0.25
    with pytest.raises(KeyError):
        tuning.summary_value({"eval": {}}, "eval.success_rate")


def test_overrides_are_toml_values_the_recipe_parses_back():
    assert tuning.trial_overrides({"a.b": 0.1, "c": 3, "d": "tpe", "e": True}) == ["a.b=0.1", "c=3", 'd="tpe"', "e=true"]


def test_multi_objective_studies_do_not_prune():
    settings = TuneSettings(objectives=[{"metric": "a"}, {"metric": "b", "direction": "minimize"}],
                            space={"seed": {"low": 0, "high": 3}})
    assert isinstance(tuning._pruner(settings), optuna.pruners.NopPruner)


# -- study.json is read back through its typed model (StudyInfo) --------------------------------


@pytest.mark.parametrize("content, said", [
    ("{oops", "is not valid JSON (Expecting property name enclosed in double quotes at line 1 column 2)"),
    ("[1]", "holds a list, not the object tunekit writes"),
    ('{"study": "../x"}', "study = '../x' is not a study name"),
    ('{"study": "s", "objectives": [{"metric": 3}]}', "objectives.0.metric"),
    ('{"study": "s", "objectives": "eval.success_rate"}', "objectives = 'eval.success_rate'"),
    ('{"study": "s", "trials": 0}', "trials = 0 must be >= 1"),
    ('{"study": "s", "overrides": "seed=1"}', "overrides = 'seed=1' must be a list"),
    (b"\xff\xfe{}", "is not UTF-8 text"),
])
def test_tune_show_refuses_a_damaged_study_json_naming_the_file_and_key(tmp_path, content, said):
    from click.testing import CliRunner

    from tunekit.cli import cli

    folder = tmp_path / "study"
    folder.mkdir()
    path = folder / "study.json"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    (folder / "study.db").write_bytes(b"")
    result = CliRunner().invoke(cli, ["tune", "show", str(folder)], catch_exceptions=False)
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.split())
    assert "study file" in text and "study.json" in text and said in text and "Traceback" not in result.output


def test_a_study_json_tunekit_wrote_reads_back_typed(tmp_path):
    from tunekit.runfolder import write_json_atomic

    write_json_atomic(tmp_path / "study.json", {"study": "s", "recipe": "r.toml", "overrides": ["seed=1"],
                                                "storage": "sqlite:///x.db", "trials": 2,
                                                "objectives": [{"metric": "eval.success_rate", "direction": "maximize"}]})
    info = tuning.read_study_info(tmp_path)
    assert (info.study, info.trials, info.objectives[0].metric) == ("s", 2, "eval.success_rate")
