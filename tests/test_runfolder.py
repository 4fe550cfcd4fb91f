"""Run folders stay readable whatever happens: every file parses after a crash or Ctrl-C."""

import json

import pytest

from tunekit.errors import TunekitError
from tunekit.runfolder import RunFolder
from tunekit.recipe import load_recipe
from tests.test_recipe import BASE


@pytest.fixture
def recipe(toy_plugins, write):
    return load_recipe(write("toy.toml", BASE), ["seed=11"])


def test_a_new_run_folder_holds_the_resolved_recipe_and_run_info(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path / "runs")
    folder.start(recipe, {"tunekit": "0.1.0"}, "cpu")
    assert folder.path.name.startswith("toy-") and folder.checkpoints_dir.is_dir() and folder.plots_dir.is_dir()
    info = folder.read_info()
    assert (info["status"], info["seed"], info["overrides"], info["device"]) == ("running", 11, ["seed=11"], "cpu")
    assert load_recipe(folder.recipe_path).resolved() == recipe.resolved()


def test_run_info_records_the_versions_a_result_depends_on(recipe, tmp_path):
    import platform

    import torch

    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {"tunekit": "0.1.0"}, "cpu")
    versions = folder.read_info()["versions"]
    assert set(versions) == {"python", "tunekit", "torch", "rsl-rl-lib", "gymnasium", "optuna", "numpy"}
    assert versions["python"] == platform.python_version()
    assert versions["torch"] == torch.__version__
    assert all(versions[name] for name in versions)  # all installed where the tests run


def test_two_runs_in_the_same_second_get_distinct_folders(recipe, tmp_path):
    a = RunFolder.create(recipe.name, root=tmp_path)
    b = RunFolder.create(recipe.name, root=tmp_path)
    assert a.path != b.path


def test_out_refuses_a_folder_that_already_holds_a_run(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, out=tmp_path / "mine")
    folder.start(recipe, {}, "cpu")
    with pytest.raises(TunekitError, match="already holds a run"):
        RunFolder.create(recipe.name, out=tmp_path / "mine")


def test_metrics_are_flushed_per_record_and_a_torn_line_is_skipped(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.log({"episode": 1, "steps": 12})
    # readable by another process before close: the line is already flushed
    assert json.loads(folder.metrics_path.read_text().splitlines()[0]) == {"episode": 1, "steps": 12}
    with open(folder.metrics_path, "a") as handle:
        handle.write('{"episode": 2, "ste')  # a crash mid-write
    assert folder.read_metrics() == [{"episode": 1, "steps": 12}]


def test_ctrl_c_marks_the_run_interrupted_and_keeps_its_files(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {}, "cpu")
    with pytest.raises(KeyboardInterrupt):
        with folder.recording():
            folder.log({"episode": 1})
            raise KeyboardInterrupt
    info = folder.read_info()
    assert info["status"] == "interrupted" and info["ended"]
    assert folder.read_metrics() == [{"episode": 1}]


def test_a_crash_marks_the_run_failed_with_the_error(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {}, "cpu")
    with pytest.raises(ZeroDivisionError):
        with folder.recording():
            1 / 0
    assert folder.read_info()["status"] == "failed"
    assert "ZeroDivisionError" in folder.read_info()["error"]


def test_checkpoints_are_atomic_and_latest_points_at_the_newest(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    assert folder.latest_checkpoint() is None
    folder.save_checkpoint({"episode": 4}, "episode-4")
    folder.save_checkpoint({"episode": 8}, "episode-8")
    assert folder.latest_checkpoint().name == "episode-8.pt"
    assert not list(folder.checkpoints_dir.glob(".*tmp*"))


def test_opening_something_that_is_not_a_run_is_a_clear_error(tmp_path):
    with pytest.raises(TunekitError, match="not a tunekit run folder"):
        RunFolder.open(tmp_path)
