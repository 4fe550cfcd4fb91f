"""tunekit tune: trials are recipe + overrides run by the runner; failures are recorded, the study goes on."""

import json

import optuna
import pytest
from click.testing import CliRunner

from tests.experiment import tune_recipes
from tunekit.cli import cli
from tunekit.errors import TunekitError
from tunekit.procedures import tune as tuning


def test_a_local_study_runs_every_trial_into_its_own_run_folder(fresh_plugins, tmp_path):
    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=4, bad_max_steps=0))  # max_steps = 0 is invalid
    study, folder = tuning.tune(recipe, study_dir=tmp_path / "study")
    assert (folder / "study.db").exists() and json.loads((folder / "study.json").read_text())["trials"] == 4
    states = [t.state for t in study.trials]
    assert len(states) == 4
    failed = [t for t in study.trials if t.state == optuna.trial.TrialState.FAIL]
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert all(t.params["env.max_steps"] == 0 for t in failed)
    assert all("env.max_steps" in t.user_attrs["error"] for t in failed)  # recorded with its error
    assert complete, "at least one trial with a valid max_steps"
    for trial in complete:
        run = tmp_path / "study" / "trials" / f"trial-{trial.number:04d}"
        summary = json.loads((run / "summary.json").read_text())
        assert trial.value == summary["eval"]["success_rate"]
        assert f"agent.initial_move={trial.params['agent.initial_move']!r}" in json.loads((run / "run.json").read_text())["overrides"]


def test_the_same_seed_samples_the_same_trials(fresh_plugins, tmp_path):
    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=2))
    a, _ = tuning.tune(recipe, study_dir=tmp_path / "a")
    b, _ = tuning.tune(recipe, study_dir=tmp_path / "b")
    assert [t.params for t in a.trials] == [t.params for t in b.trials]
    assert a.metric_names == ["eval.success_rate"]  # what optuna-dashboard shows instead of "Objective 0"


def test_show_prints_the_best_trials_and_writes_plots_and_the_best_recipe(fresh_plugins, tmp_path):
    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=3))
    tuning.tune(recipe, study_dir=tmp_path / "study")
    result = CliRunner().invoke(cli, ["tune", "show", str(tmp_path / "study")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "eval.success_rate" in result.output and "agent.initial_move" in result.output
    assert (tmp_path / "study" / "plots" / "history.png").stat().st_size > 0
    best = (tmp_path / "study" / "best-recipe.toml").read_text()
    assert best.startswith("# tunekit run") and "initial_move" in best
    again = CliRunner().invoke(cli, ["validate", str(tmp_path / "study" / "best-recipe.toml")])
    assert again.exit_code == 0, again.output


def test_an_objective_missing_from_the_summary_stops_the_study_with_the_keys_that_exist(fresh_plugins, tmp_path):
    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=3, metric="eval.sucess_rate"))
    with pytest.raises(TunekitError, match="'eval.sucess_rate' is not in the trial's summary.json.*eval.success_rate"):
        tuning.tune(recipe, study_dir=tmp_path / "study")


def test_a_poor_trial_is_pruned_on_its_periodic_tests(fresh_plugins, tmp_path, monkeypatch):
    # a pruner that prunes every reported value below 2 (success rates never exceed 1)
    monkeypatch.setattr(tuning, "_pruner", lambda settings: optuna.pruners.ThresholdPruner(lower=2.0))
    recipe = tmp_path / "learn.toml"
    recipe.write_text(tune_recipes.learning(recipe, trials=1, env_steps=2000))
    study, folder = tuning.tune(recipe, study_dir=tmp_path / "study")
    trial = study.trials[0]
    assert trial.state == optuna.trial.TrialState.PRUNED
    assert trial.intermediate_values, "the periodic test result reached optuna"
    run = json.loads((folder / "trials" / "trial-0000" / "run.json").read_text())
    assert run["status"] == "stopped" and "pruned" in run["reason"]


def test_running_a_study_again_adds_trials_only_up_to_its_budget(fresh_plugins, tmp_path):
    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=2))
    tuning.tune(recipe, study_dir=tmp_path / "study")
    study, _ = tuning.tune(recipe, study_dir=tmp_path / "study")  # already holds 2: nothing to run
    assert len(study.trials) == 2
    study, _ = tuning.tune(recipe, trials=3, study_dir=tmp_path / "study")  # a larger budget runs the difference
    assert len(study.trials) == 3


def test_a_trial_created_past_the_budget_by_a_worker_race_is_marked_surplus_and_not_counted(fresh_plugins, tmp_path):
    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=2))
    study, folder = tuning.tune(recipe, study_dir=tmp_path / "study")
    # a second worker that checked the budget before the first one's last trial was created
    setup = tuning.StudySetup(str(recipe), [], str(folder), f"sqlite:///{folder / 'study.db'}", study.study_name, 2)
    settings = tuning.load_recipe(recipe).settings["tune"]
    late = tuning.open_study(setup, settings)
    late.optimize(tuning.Objective(setup, settings), n_trials=1, catch=(Exception,))
    surplus = late.trials[-1]
    assert surplus.number == 2 and surplus.state == optuna.trial.TrialState.FAIL
    assert "already held its 2 trials" in surplus.user_attrs[tuning.SURPLUS]
    assert not (folder / "trials" / "trial-0002").exists(), "a surplus trial runs nothing"
    assert [t.number for t in tuning.budget_holders(late)] == [0, 1] == [t.number for t in tuning.visible_trials(late)]
    result = CliRunner().invoke(cli, ["tune", "show", str(folder)], catch_exceptions=False)
    title = result.output.split("┏")[0]
    assert "2 complete" in title and "fail" not in title, result.output
