"""Distributed tuning on a real PostgreSQL server: two worker processes share one study, and a
worker killed mid-trial has its trial taken over by another.

Needs ``TUNEKIT_TEST_POSTGRES_URL`` (``.ci/run`` starts a server with ``.ci/postgres.sh`` and sets it).
"""

import os
import signal
import subprocess
import sys
import time
import uuid

import optuna
import pytest

from tests.experiment import tune_recipes
from tunekit.procedures import tune as tuning

URL = os.environ.get("TUNEKIT_TEST_POSTGRES_URL")
pytestmark = pytest.mark.skipif(not URL, reason="set TUNEKIT_TEST_POSTGRES_URL (CI starts a server)")


def _tunekit(*args, **kwargs):
    env = {**os.environ, "TUNEKIT_DISABLE_PLUGIN_AUTOLOAD": "1"}
    return subprocess.Popen([sys.executable, "-m", "tunekit.cli", "tune", *map(str, args)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)


def test_two_worker_processes_share_one_study(fresh_plugins, tmp_path):
    recipe = tmp_path / "search.toml"
    recipe.write_text(tune_recipes.search(recipe, trials=4))
    study_name = f"two-workers-{uuid.uuid4().hex[:8]}"
    study, _ = tuning.tune(recipe, storage=URL, study=study_name, workers=2, study_dir=tmp_path / "study")
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 4 == len(tuning.visible_trials(study)), "exactly the budget, though both workers raced for it"
    assert len({t.user_attrs["worker"] for t in done}) == 2, "both processes ran trials"


def test_a_killed_workers_trial_is_taken_over(fresh_plugins, tmp_path):
    recipe = tmp_path / "learn.toml"
    recipe.write_text(tune_recipes.learning(recipe, trials=1, env_steps=400))
    study_name = f"takeover-{uuid.uuid4().hex[:8]}"
    # worker 1 gets a budget far too long to finish, and is killed mid-trial
    first = _tunekit(recipe, "train.env_steps=10000000", "--storage", URL, "--study", study_name,
                     "--dir", tmp_path / "one", start_new_session=True)
    storage = optuna.storages.RDBStorage(URL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            trials = optuna.load_study(study_name=study_name, storage=storage).trials
        except KeyError:
            trials = []
        # running, with its parameters drawn: killed before the draw, a trial has none to retry with
        if any(t.state == optuna.trial.TrialState.RUNNING and t.params for t in trials):
            break
        assert first.poll() is None, first.stdout.read()
        time.sleep(0.5)
    else:
        pytest.fail("worker 1 never started its trial")
    time.sleep(2)
    os.killpg(first.pid, signal.SIGKILL)
    first.wait(timeout=30)
    time.sleep(4)  # longer than grace_s = 3: the trial's heartbeat is now stale
    second = _tunekit(recipe, "--storage", URL, "--study", study_name, "--trials", "2", "--dir", tmp_path / "two")
    output, _ = second.communicate(timeout=300)
    assert second.returncode == 0, output
    trials = optuna.load_study(study_name=study_name, storage=storage).trials
    stale = trials[0]
    assert stale.state == optuna.trial.TrialState.FAIL
    retried = [t for t in trials if optuna.storages.RetryHeartbeatStaleTrialCallback.retried_trial_number(t) == stale.number]
    assert retried and retried[0].state == optuna.trial.TrialState.COMPLETE
    assert retried[0].params == stale.params
