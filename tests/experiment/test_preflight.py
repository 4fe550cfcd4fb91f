"""validate is the preflight of run; a run's life (stale status, secrets, Ctrl-C) holds up against misuse."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from tests.experiment import tune_recipes
from tests.experiment.conftest import tiny
from tunekit.errors import RunError, TunekitError
from tunekit.experiment.preflight import estimate_memory, preflight
from tunekit.runfolder import RunFolder
from tunekit.experiment.runner import run

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("change, message", [
    ({"observation.n_components": 500}, "more than the 101 sweep points"),
    ({"env.num_envs": 10**9}, r"would allocate about .* GiB .* \[env\].num_envs training batch"),
    ({"agent.buffer_size": 10**12}, r"\[agent\].buffer_size replay"),
])
def test_what_only_building_reveals_is_refused_before_a_run_folder_exists(fresh_plugins, tmp_path, change, message):
    recipe = tiny(**change)
    with pytest.raises(TunekitError, match=message):
        run(recipe, runs_root=tmp_path / "runs")
    assert not (tmp_path / "runs").exists()


def test_the_preflight_builds_what_training_trains(fresh_plugins):
    built = preflight(tiny(), "cpu")
    assert built.env.num_envs == 4 and built.observation.fitted and built.agent.replay is not None


def test_the_memory_estimate_grows_with_the_batch(fresh_plugins):
    small, large = (estimate_memory(tiny(**{"env.num_envs": n}), 2, 101) for n in (4, 4000))
    batch = "[env].num_envs training batch"
    assert large[batch] == 1000 * small[batch] > 0
    assert {k: v for k, v in large.items() if k != batch} == {k: v for k, v in small.items() if k != batch}


def test_a_recipe_with_nothing_to_tune_is_refused(fresh_plugins):
    from tunekit.recipe import recipe_from_dict

    with pytest.raises(TunekitError, match=r"no \[filter\] table"):
        preflight(recipe_from_dict({"name": "empty"}), "cpu")


def test_rich_markup_in_a_value_is_shown_literally(fresh_plugins, tmp_path):
    from tunekit.cli import cli

    for kind in ("[/bold]", "[link=https://example.org]td3"):
        (tmp_path / "r.toml").write_text(f'[filter]\nkind = "{kind}"\n')
        result = CliRunner().invoke(cli, ["validate", str(tmp_path / "r.toml")])
        assert result.exit_code == 2 and kind in result.output, result.output


def test_run_json_never_holds_a_password(fresh_plugins, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["tunekit", "tune", "r.toml", "--storage", "postgresql://u:hunter2@db/x"])
    folder = RunFolder.create("r", out=tmp_path / "run")
    folder.start(tiny(), {}, "cpu")
    stored = (tmp_path / "run" / "run.json").read_text()
    assert "hunter2" not in stored and "postgresql://u:***@db/x" in json.loads(stored)["command"]


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_running_status_whose_process_is_gone_is_stale(tmp_path):
    folder = RunFolder.create("r", out=tmp_path / "run")
    folder.update_info(status="running", pid=_dead_pid(), host=os.uname().nodename)
    assert folder.running_process()[0] == "stale"
    assert "its process" in folder.stale_note() and "--resume" in folder.stale_note()


def test_resume_refuses_a_run_whose_process_still_runs(fresh_plugins, tmp_path):
    from tunekit.experiment.runner import resume

    folder = RunFolder.create("r", out=tmp_path / "run")
    folder.start(tiny(), {}, "cpu")
    folder.update_info(pid=os.getppid())  # a live process that is not this one
    with pytest.raises(TunekitError, match="is still running"):
        resume(folder.path)


def test_a_study_in_which_every_trial_failed_exits_1(fresh_plugins, tmp_path):
    from tunekit.procedures import tune as tuning

    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=2).replace("choices = [40, 40]", "choices = [0]"))
    with pytest.raises(RunError, match="no completed trial") as error:
        tuning.tune(recipe, study_dir=tmp_path / "study")
    assert error.value.exit_code == 1


def test_a_refused_tune_start_leaves_no_folder(fresh_plugins, tmp_path, monkeypatch):
    from tunekit.procedures import tune as tuning

    monkeypatch.chdir(tmp_path)
    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=1))
    with pytest.raises(TunekitError, match=r"postgresql://u:\*\*\*@127.0.0.1:1/x") as error:
        tuning.tune(recipe, storage="postgresql://u:hunter2@127.0.0.1:1/x")
    assert "hunter2" not in str(error.value)
    assert not (tmp_path / "studies").exists()


def test_a_second_ctrl_c_exits_130(tmp_path):
    recipe = tmp_path / "long.toml"
    recipe.write_text(tiny(**{"train.env_steps": 10**8}).to_toml())
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TUNEKIT_QUIET": "1"}
    process = subprocess.Popen([sys.executable, "-m", "tunekit", "run", str(recipe), "--out", str(tmp_path / "run")],
                               cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "run" / "metrics.jsonl").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        process.send_signal(signal.SIGINT)
        time.sleep(0.05)
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=60) == 130
    finally:
        if process.poll() is None:
            process.kill()
