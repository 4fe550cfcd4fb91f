"""Run folders stay readable whatever happens: every file parses after a crash or Ctrl-C."""

import json

import pytest

from tunekit.errors import TunekitError
from tunekit.records import RecordError
from tunekit.runfolder import RunFolder
from tunekit.safety import UnsafeFileError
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
    assert (info.status, info.seed, info.overrides, info.device) == ("running", 11, ["seed=11"], "cpu")
    assert load_recipe(folder.recipe_path).resolved() == recipe.resolved()


def test_run_info_records_the_versions_a_result_depends_on(recipe, tmp_path):
    import platform

    import torch

    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {"tunekit": "0.1.0"}, "cpu")
    versions = folder.read_info().versions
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
    assert info.status == "interrupted" and info.ended
    assert folder.read_metrics() == [{"episode": 1}]


def test_a_crash_marks_the_run_failed_with_the_error(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {}, "cpu")
    with pytest.raises(ZeroDivisionError):
        with folder.recording():
            1 / 0
    assert folder.read_info().status == "failed"
    assert "ZeroDivisionError" in folder.read_info().error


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


# -- run.json and summary.json are read back through their typed models ------------------------


def _run_json(folder, **fields):
    info = json.loads((folder.path / "run.json").read_text())
    info.update(fields)
    (folder.path / "run.json").write_text(json.dumps(info))


@pytest.mark.parametrize("field, value, said", [
    ("pid", 10**30, f"pid = {10**30} is not a process id (an integer from 1 to 2147483647)"),
    ("pid", -1, "pid = -1 is not a process id"),
    ("pid", 0, "pid = 0 is not a process id"),
    ("pid", "42", "pid = '42' must be an integer"),
    ("resumes", "not a list", "resumes = 'not a list' must be a list"),
    ("resumes", [{"command": "x"}], "resumes.0.at is missing"),
    ("device", "rm -rf /", "device = 'rm -rf /' is not a torch device; use 'cpu', 'cuda', 'cuda:N' or 'mps'"),
    ("device", 5, "device = 5 must be text"),
    ("status", "done", "status = 'done' must be one of 'running', 'completed'"),
    ("seed", 1.5, "seed = 1.5 must be an integer"),
    ("overrides", [1], "overrides.0 = 1 must be text"),
])
def test_a_run_json_value_tunekit_never_writes_is_refused_naming_the_file_and_key(recipe, tmp_path, field, value, said):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {}, "cpu")
    _run_json(folder, **{field: value})
    with pytest.raises(RecordError) as caught:
        RunFolder.open(folder.path).read_info()
    message = str(caught.value)
    assert message.startswith(f"run.json {str(folder.path / 'run.json')!r} is not what tunekit writes: ")
    assert said in message and "\n" not in message and caught.value.exit_code == 2


def test_a_run_json_of_a_pid_that_cannot_be_a_process_is_not_reported_as_running(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {}, "cpu")
    _run_json(folder, pid=-1)  # os.kill(-1, 0) signals every process: it would always look alive
    with pytest.raises(RecordError, match="pid = -1 is not a process id"):
        folder.running_process()


def test_run_json_keys_tunekit_does_not_know_are_kept_when_it_is_rewritten(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {}, "cpu")
    _run_json(folder, written_by_a_newer_tunekit={"a": 1})
    folder.update_info(status="completed")
    assert json.loads((folder.path / "run.json").read_text())["written_by_a_newer_tunekit"] == {"a": 1}


def test_update_info_refuses_to_write_a_value_run_json_cannot_hold(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.start(recipe, {}, "cpu")
    before = (folder.path / "run.json").read_text()
    with pytest.raises(RecordError, match="status = 'paused' must be one of"):
        folder.update_info(status="paused")
    assert (folder.path / "run.json").read_text() == before


@pytest.mark.parametrize("content, said", [
    ('{"eval": {"success_rate": 2}}', "eval.success_rate = 2 must be <= 1"),
    ('{"eval": [1]}', "eval = [1] must be an object"),
    ('{"train": {"env_steps": -5}}', "train.env_steps = -5 must be >= 0"),
    ('{"results": "x"}', "results = 'x' must be an object"),
    ("[1, 2]", "holds a list, not the object tunekit writes"),
    ("{oops", "is not valid JSON"),
])
def test_a_damaged_summary_is_refused_naming_the_key(recipe, tmp_path, content, said):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    (folder.path / "summary.json").write_text(content)
    with pytest.raises(RecordError, match="summary.json") as caught:
        folder.read_summary()
    assert said in str(caught.value)


def test_a_summary_reads_back_as_written(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path)
    folder.write_summary({"agent": "td3", "eval": {"success_rate": 0.5, "episodes": 2, "oracle_ratio": 1.1},
                          "train": {"env_steps": 20}})
    summary = folder.read_summary()
    assert (summary.eval.success_rate, summary.eval.episodes, summary.train.env_steps) == (0.5, 2, 20)
    assert summary.eval.model_dump()["oracle_ratio"] == 1.1  # figures the model does not name are kept


# -- nothing is read or written through a link inside a run folder ------------------------------


def test_a_checkpoint_folder_that_is_a_link_is_refused_and_nothing_lands_outside(recipe, tmp_path):
    folder = RunFolder.create(recipe.name, root=tmp_path / "runs")
    folder.start(recipe, {}, "cpu")
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    folder.checkpoints_dir.rmdir()
    (folder.path / "checkpoints").symlink_to(outside)
    with pytest.raises(UnsafeFileError, match=r"checkpoint folder '.*checkpoints' is a symbolic link \(to '.*elsewhere'\)"):
        RunFolder.open(folder.path)
    with pytest.raises(UnsafeFileError, match="is a symbolic link"):
        folder.save_checkpoint({"episode": 4}, "last")
    assert list(outside.iterdir()) == []


@pytest.mark.parametrize("name", ["metrics.jsonl", "run.json", "summary.json", "checkpoints/LATEST",
                                  "checkpoints/last.pt"])
def test_a_file_of_the_run_folder_that_is_a_link_is_neither_read_nor_written(recipe, tmp_path, name):
    folder = RunFolder.create(recipe.name, root=tmp_path / "runs")
    folder.start(recipe, {}, "cpu")
    target = tmp_path / "victim"
    target.write_text("{}")
    (folder.path / name).unlink(missing_ok=True)
    (folder.path / name).symlink_to(target)
    with pytest.raises(UnsafeFileError, match="is a symbolic link"):
        {"metrics.jsonl": lambda: folder.log({"episode": 1}), "run.json": lambda: folder.update_info(status="failed"),
         "summary.json": lambda: folder.write_summary({}), "checkpoints/LATEST": folder.latest_checkpoint,
         "checkpoints/last.pt": lambda: folder.save_checkpoint({}, "last")}[name]()
    assert target.read_text() == "{}"
