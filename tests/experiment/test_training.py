"""The training loop: metrics rows, summary keys, TensorBoard, plots, checkpoints, resume, bad input."""

import json
import shutil
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from tests.experiment.conftest import tiny
from tunekit.cli import cli
from tunekit.errors import TunekitError
from tunekit.experiment import runner
from tunekit.events import listening
from tunekit.runfolder import RunFolder
from tunekit.env.evaluation import evaluate
from tunekit.experiment.loop import WALL_CLOCK_KEYS
from tunekit.experiment.summary import train_summary
from tunekit.runs import load_trained

SUMMARY_KEYS = {
    "eval": ["success_rate", "mean_steps", "median_steps", "episodes", "oracle_ratio", "oracle_steps_mean",
             "steps_to_zstar", "mean_steps_all", "oracle_ratio_all", "units", "num_units"],
    "train": ["env_steps", "episodes", "seconds", "episodes_to_converge"],
}


def _rows(folder):
    out = []
    for record in RunFolder(folder).read_metrics():
        out.append({k: v for k, v in record.items() if k not in WALL_CLOCK_KEYS})
    return out


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One tiny finished TD3 run, shared by the read-only tests below."""
    out = tmp_path_factory.mktemp("runs") / "tiny"
    result = runner.run(tiny(), out=out)
    return out, result.summary


def test_summary_has_the_promised_keys(finished):
    _, summary = finished
    for block, keys in SUMMARY_KEYS.items():
        for key in keys:
            assert key in summary[block], f"summary.json lacks {block}.{key}"
    assert summary["train"]["env_steps"] >= 480 and summary["eval"]["episodes"] == 8


def test_metrics_rows_tensorboard_and_plots_are_written(finished):
    folder, summary = finished
    rows = _rows(folder)
    episodes = [r for r in rows if r["type"] == "episode"]
    tests = [r for r in rows if r["type"] == "test"]
    assert len(episodes) == summary["train"]["episodes"]
    first = episodes[-1]
    for key in ("steps", "return", "success", "reward/goal", "reward/limit", "reward/direction", "q_fixed", "loss/critic"):
        assert key in first, key
    # a test after every 4 training episodes: on the step the count reaches 4k (4 envs may end together)
    assert all(4 * (k + 1) <= t["episode"] < 4 * (k + 1) + 4 for k, t in enumerate(tests)) and len(tests) >= 3
    assert all(len(t["steps"]) == 4 and 0 <= t["success_rate"] <= 1 for t in tests)
    assert list(folder.glob("events.out.tfevents.*")), "no TensorBoard event file in the run folder"
    for name in ("tuning_steps.png", "reward_q.png", "s11_curves.png"):
        assert (folder / "plots" / name).stat().st_size > 1000, name
    assert (folder / "observation.pt").exists()
    assert (folder / "checkpoints" / "final.pt").exists()


PINNED = Path(__file__).with_name("pinned_tiny_run.json")  # written by the code before the issue-16 split, re-pinned when easy-2 was recalibrated (corners over units)


def _close(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return b == pytest.approx(a, rel=1e-5, abs=1e-7)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    return a == b


def test_the_tiny_seeded_run_writes_the_pinned_metrics(finished):
    """Refactoring must not change what a seeded run does: every row, key order and value, as pinned."""
    folder, _ = finished
    pinned, rows = json.loads(PINNED.read_text())["rows"], _rows(folder)
    assert len(rows) == len(pinned)
    for i, (want, got) in enumerate(zip(pinned, rows)):
        assert list(got) == list(want), f"row {i}: keys {list(got)} differ from the pinned {list(want)}"
        changed = {k: (want[k], got[k]) for k in want if not _close(want[k], got[k])}
        assert not changed, f"row {i} ({want['type']}): pinned -> now {changed}"


def test_load_trained_gives_back_the_policy_the_run_evaluated(finished, tmp_path):
    folder, summary = finished
    trained = load_trained(folder)
    assert trained.checkpoint.name == "final.pt" and trained.built.env.num_envs == 1
    assert trained.fingerprint["agent"] == "td3" and trained.step_size == trained.recipe.env.step_size
    torch.manual_seed(trained.recipe.seed)
    assert evaluate(trained.built.env, trained.built.agent, trained.recipe.eval).summary() == summary["eval"]
    bare = tmp_path / "bare"
    shutil.copytree(folder, bare)
    shutil.rmtree(bare / "checkpoints")
    with pytest.raises(TunekitError, match="the run holds no saved policy"):
        load_trained(bare)
    with pytest.raises(TunekitError, match="transfer.source = .*: no such run folder"):
        load_trained(tmp_path / "nowhere", key="transfer.source")


def test_episodes_to_converge_is_the_test_after_which_every_test_succeeded():
    """A streak of at least five successful tests must end the run."""
    class Loop:
        env_steps, episodes, seconds, stopped_early, built = 0, 0, 0.0, False, None
        tests = [{"episodes": e, "env_steps": 10 * e, "seconds": e, "success_rate": s}
                 for e, s in ((4, 0.0), (8, 1.0), (12, 0.5), (16, 1.0), (20, 1.0), (24, 1.0), (28, 1.0), (32, 1.0))]

    out = train_summary(Loop())
    assert (out["episodes_to_converge"], out["env_steps_to_converge"], out["episodes_to_95"]) == (16, 160, 8)
    Loop.tests[-3] = dict(Loop.tests[-3], success_rate=0.9)
    short = train_summary(Loop())  # two lucky tests at the end are no convergence
    assert short["episodes_to_converge"] is None and short["final_success_streak_tests"] == 2


def test_episodes_to_95_is_the_first_test_with_at_least_95_percent_tuned():
    class Loop:
        env_steps, episodes, seconds, stopped_early, built = 0, 0, 0.0, False, None
        tests = [{"episodes": e, "env_steps": 10 * e, "seconds": e, "success_rate": s}
                 for e, s in ((4, 0.9), (8, 0.94), (12, 0.95), (16, 0.5), (20, 1.0))]

    out = train_summary(Loop())
    assert (out["episodes_to_95"], out["env_steps_to_95"], out["seconds_to_95"]) == (12, 120, 12)
    Loop.tests = Loop.tests[:2]
    assert train_summary(Loop())["episodes_to_95"] is None


def test_an_interrupted_and_resumed_run_writes_the_same_metrics(finished, tmp_path):
    reference, summary = finished
    out = tmp_path / "resumed"

    def interrupt(progress, metrics):
        if metrics["episodes"] >= 12:  # after the checkpoint of episode 8, before the next
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), listening(interrupt):
        runner.run(tiny(), out=out)
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    resumed = runner.resume(out)
    assert _rows(out) == _rows(reference)
    assert resumed.summary["eval"] == summary["eval"]
    assert json.loads((out / "run.json").read_text())["status"] == "completed"


def test_resume_of_a_finished_run_is_refused(finished):
    folder, _ = finished
    with pytest.raises(TunekitError, match="already completed"):
        runner.resume(folder)


def test_resume_of_a_folder_that_is_no_run_is_refused(tmp_path):
    with pytest.raises(TunekitError, match="not a tunekit run folder"):
        runner.resume(tmp_path)


def test_resume_with_a_checkpoint_of_another_filter_is_refused_and_touches_nothing(finished, tmp_path):
    source, _ = finished
    out = tmp_path / "other"
    recipe = tiny(**{"filter.preset": "paper-4"})

    def interrupt(progress, metrics):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), listening(interrupt):
        runner.run(recipe, out=out)
    shutil.copy(source / "checkpoints" / "final.pt", out / "checkpoints" / "final.pt")
    (out / "checkpoints" / "LATEST").write_text("final.pt\n")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(TunekitError, match="another filter"):
        runner.resume(out)
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before


def test_resume_without_a_checkpoint_says_so(tmp_path):
    out = tmp_path / "early"

    def interrupt(progress, metrics):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), listening(interrupt):
        runner.run(tiny(**{"train.checkpoint_every_episodes": 1000}), out=out)
    with pytest.raises(TunekitError, match="no checkpoint to resume from"):
        runner.resume(out)


def test_eval_command_re_evaluates_the_trained_policy(finished):
    folder, summary = finished
    result = CliRunner().invoke(cli, ["eval", str(folder), "--episodes", "8"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    data = json.loads(_newest_eval(folder).read_text())
    assert data["eval"]["success_rate"] == summary["eval"]["success_rate"]  # same protocol, same starts
    other = CliRunner().invoke(cli, ["eval", str(folder), "--episodes", "4", "--individual-seed", "7"])
    assert other.exit_code == 0, other.output
    again = json.loads(_newest_eval(folder).read_text())
    assert again["settings"]["unit_seeds"] == [7] and again["eval"]["units"] == "held-out"


def _newest_eval(folder):
    return max(folder.glob("eval-*.json"), key=lambda p: p.stat().st_mtime_ns)


def test_eval_command_on_a_folder_that_is_no_run_fails_cleanly(tmp_path):
    result = CliRunner().invoke(cli, ["eval", str(tmp_path)])
    assert result.exit_code == 2 and "not a tunekit run folder" in result.output


def test_checkpoint_holds_agent_replay_rng_env_and_observation(finished):
    folder, _ = finished
    state = torch.load(folder / "checkpoints" / "final.pt", weights_only=False)
    assert {"agent", "observation", "env", "loop", "rng", "fingerprint"} <= set(state)
    assert state["agent"]["replay"]["size"] > 0 and "position" in state["agent"]["replay"]
    assert "components" in state["observation"]
    assert state["loop"]["env_steps"] >= 480


def test_a_checkpoint_saved_before_a_filter_parameter_existed_still_loads(finished, tmp_path):
    folder, summary = finished
    copy = tmp_path / "older"
    shutil.copytree(folder, copy)
    path = copy / "checkpoints" / "final.pt"
    state = torch.load(path, weights_only=False)
    state["fingerprint"]["filter"] = {k: v for k, v in state["fingerprint"]["filter"].items() if v is not None}
    torch.save(state, path)
    result = CliRunner().invoke(cli, ["eval", str(copy), "--episodes", "8"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    state["fingerprint"]["filter"]["preset"] = "chebyshev-8"  # a parameter that is set still has to agree
    torch.save(state, path)
    refused = CliRunner().invoke(cli, ["eval", str(copy), "--episodes", "8"])
    assert refused.exit_code == 2 and "does not fit this recipe" in refused.output


MAIN_RUN = __import__("pathlib").Path(__file__).parent / "data" / "run-main-0ab3356"


def test_a_run_written_before_the_recipe_resolved_observation_and_rewards_still_evaluates(tmp_path):
    # written by tunekit at commit 0ab3356 (source-recipe.toml): its recipe.toml and fingerprint have no
    # observation and reward tables, the recipe's defaults now supply the same ones
    copy = tmp_path / "old"
    shutil.copytree(MAIN_RUN, copy)
    state = torch.load(copy / "checkpoints" / "final.pt", weights_only=False)
    assert "observation" not in state["fingerprint"] and "[observation]" not in (copy / "recipe.toml").read_text()
    result = CliRunner().invoke(cli, ["eval", str(copy), "--episodes", "2"], catch_exceptions=False)
    assert result.exit_code == 0, result.output


def test_the_run_folder_and_the_fingerprint_hold_the_resolved_observation_and_rewards(finished):
    folder, _ = finished
    written = RunFolder(folder).recipe_path.read_text()
    assert "[observation]" in written and "window = " in written and "[reward.direction]" in written
    fingerprint = torch.load(folder / "checkpoints" / "final.pt", weights_only=False)["fingerprint"]
    assert fingerprint["observation"]["n_components"] == 8 and fingerprint["observation"]["whiten"] is True
    assert fingerprint["rewards"]["direction"]["weight"] == 10.0 and "variant" in fingerprint["rewards"]["direction"]


def test_a_checkpoint_of_another_observation_is_refused_naming_what_changed(finished, tmp_path):
    folder, _ = finished
    copy = tmp_path / "other-observation"
    shutil.copytree(folder, copy)
    path = copy / "checkpoints" / "final.pt"
    state = torch.load(path, weights_only=False)
    state["fingerprint"]["observation"]["whiten"] = False
    torch.save(state, path)
    refused = CliRunner().invoke(cli, ["eval", str(copy), "--episodes", "2"])
    assert refused.exit_code == 2 and "another observation (whiten: False -> True)" in refused.output


def test_resume_with_a_checkpoint_of_other_reward_terms_is_refused_naming_them(finished, tmp_path):
    source, _ = finished
    out = tmp_path / "other-reward"

    def interrupt(progress, metrics):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), listening(interrupt):
        runner.run(tiny(), out=out)
    state = torch.load(source / "checkpoints" / "final.pt", weights_only=False)
    state["fingerprint"]["rewards"]["direction"]["weight"] = 5.0
    del state["fingerprint"]["rewards"]["limit"]
    torch.save(state, out / "checkpoints" / "final.pt")
    (out / "checkpoints" / "LATEST").write_text("final.pt\n")
    with pytest.raises(TunekitError, match=r"other reward terms .*\(reward.direction: weight: 5.0 -> 10.0; reward.limit: added\)"):
        runner.resume(out)
