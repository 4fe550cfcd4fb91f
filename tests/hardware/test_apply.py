"""tunekit apply: a run's policy tunes the loopback unit; faults leave a resumable output folder."""

import json
import types

import numpy as np
import pytest
from click.testing import CliRunner

from tunekit.errors import TunekitError
from tunekit.hardware.errors import VnaInstrumentError
from tunekit.hardware.journal import read_journal

from .conftest import FAST_ROBOT, FAST_VNA


@pytest.fixture
def loop(easy2):
    """A detuned unit: S11 is 7 dB short of the spec at power-up."""
    from tunekit.hardware.loopback import LoopbackBench

    with LoopbackBench(filter_model=easy2, unit_seed=3, start=[-1.5, 1.8], lifetime_s=60) as loopback:
        yield loopback


@pytest.fixture
def plugins(make_run, fresh_plugins):
    """The built-ins, plus coordinate-search when the agents package does not register it yet."""
    return fresh_plugins


@pytest.fixture
def run_dir(make_run):
    """A run folder whose agent is a classical tuner (no checkpoint needed) on easy-2."""
    return make_run("demo", {
        "filter": {"kind": "coupling-matrix", "preset": "easy-2", "dtype": "float64"},
        "observation": {"kind": "s11-db"},
        "agent": {"kind": "coordinate-search", "objective": "worst"},
        "env": {"max_steps": 60},
    })


@pytest.fixture
def bench_file(loop, tmp_path):
    path = tmp_path / "bench.toml"
    table = loop.bench_table(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False)
    for key in ("passband_mhz", "return_loss_db"):  # the spec comes from the trained filter
        table.pop(key)
    import tomli_w

    path.write_text("# tunekit apply RUN --bench bench.toml\n" + tomli_w.dumps({"hardware": table}))
    return path


def test_apply_tunes_the_unit(run_dir, bench_file, loop, tmp_path):
    from tunekit.cli import cli

    out = tmp_path / "applied"
    result = CliRunner().invoke(cli, ["apply", str(run_dir), "--bench", str(bench_file), "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "tuned" and report["margin_db"] >= 0
    assert report["steps"] == len(report["history"]) <= 60
    assert (out / "final.s2p").read_text().startswith("!Parameters = {R1=")
    assert "# tunekit apply: tuned" in (out / "report.md").read_text()
    np.testing.assert_allclose(report["final_positions"], loop.screws(), atol=1e-5)
    journal = read_journal(out / "journal")
    assert sum(r["type"] == "measure" for r in journal) == report["steps"] + 2  # the start, each step, the verification
    assert max(max(abs(a) for a in r["applied"]) for r in journal if r["type"] == "move") <= 0.25 + 1e-9
    assert journal[-1]["type"] == "note" and journal[-1]["margin_db"] >= 0


def test_dry_run_moves_nothing(run_dir, bench_file, loop, tmp_path):
    from tunekit.procedures.apply import apply

    before = loop.screws()
    lines = len(loop.robot.lines)
    result = apply(run_dir, bench_file, out=tmp_path / "dry", dry_run=True, max_steps=3)
    assert result.status == "dry-run" and result.steps == 3
    assert len(loop.robot.lines) == lines
    np.testing.assert_allclose(loop.screws(), before)


def test_a_fault_stops_the_apply_and_resume_finishes_it(run_dir, bench_file, loop, tmp_path):
    from tunekit.procedures.apply import apply

    out = tmp_path / "faulty"
    loop.vna.faults.arm("sweep_error")
    # the error fires at the sweep after set-up: the first measurement of the episode
    with pytest.raises(VnaInstrumentError, match="-240"):
        apply(run_dir, bench_file, out=out)
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "fault" and report["error"]["type"] == "VnaInstrumentError"
    assert "--resume" in report["resume"]
    assert read_journal(out / "journal")[-1]["type"] == "fault"

    result = apply(run_dir, bench_file, out=out, resume=True)
    assert result.status == "tuned" and result.report["sessions"] == 2


def test_apply_through_a_transfer_run(run_dir, bench_file, plugins, tmp_path):
    """--transfer: the old policy acts through the transfer run's mapping (here: none, the identity)."""
    from tunekit.errors import TunekitError
    from tunekit.runfolder import RunFolder
    from tunekit.procedures.apply import apply
    from tunekit.recipe import recipe_from_dict

    with pytest.raises(TunekitError, match=r"no \[transfer\] table"):
        apply(run_dir, bench_file, transfer_dir=run_dir, out=tmp_path / "t")
    recipe = recipe_from_dict({"name": "to-bench", "transfer": {"kind": "none", "source": str(run_dir)}})
    folder = RunFolder.create("to-bench", root=tmp_path, out=tmp_path / "transfer")
    folder.start(recipe, plugins.versions(), "cpu")
    result = apply(run_dir, bench_file, transfer_dir=folder.path, out=tmp_path / "through")
    assert result.status == "tuned" and result.report["transfer"]["mapping"] == "none"


def test_chart_marks_the_spec_line():
    from tunekit.filters.base import Spec
    from tunekit.procedures.apply import s11_chart

    f = np.linspace(720, 760, 81)
    chart = s11_chart(f, -25 * np.exp(-((f - 739) / 6) ** 2), Spec((731.0, 747.0), 20.0), width=40, height=8)
    assert "-" in chart and "|" in chart and "MHz" in chart


def test_apply_loads_a_trained_checkpoint(plugins, bench_file, tmp_path):
    """A learner's run folder: the agent state and the PCA fit come from checkpoints/final.pt."""
    from tunekit.runfolder import RunFolder
    from tunekit.runs.build import build, fingerprint
    from tunekit.runs.checkpoint import CHECKPOINT_FORMAT
    from tunekit.procedures.apply import apply
    from tunekit.recipe import recipe_from_dict

    recipe = recipe_from_dict({
        "name": "ddpg-demo", "seed": 2, "filter": {"kind": "coupling-matrix", "preset": "easy-2"},
        "observation": {"kind": "pca", "n_components": 4, "num_samples": 64}, "agent": {"kind": "ddpg"},
        "env": {"max_steps": 4},
    })
    folder = RunFolder.create("ddpg-demo", root=tmp_path, out=tmp_path / "ddpg")
    folder.start(recipe, plugins.versions(), "cpu")
    built = build(recipe, "cpu", num_envs=1)
    state = {"format": CHECKPOINT_FORMAT, "fingerprint": fingerprint(built), "agent": built.agent.state_dict(),
             "observation": built.observation.state_dict()}
    folder.save_checkpoint(state, "final")
    result = apply(folder.path, bench_file, out=tmp_path / "out")
    assert result.status in ("tuned", "budget") and result.steps <= 4
    assert result.report["checkpoint"].endswith("final.pt") and result.report["agent"] == "ddpg"


# -- a bench whose safety cannot be switched off, and an apply that survives kill -9 ---------------


@pytest.mark.parametrize("overrides, message", [
    (["hardware.screw_low=-inf", "hardware.screw_high=inf", "hardware.max_move=inf"], "finite number"),
    (["hardware.screw_low=nan"], "finite number"),
    (["hardware.max_move=[0.25, nan]"], "finite number"),
    (["hardware.max_move=7"], "larger than the span between the soft limits"),
    (["hardware.robot.travel=[-2.0, 2.0]"], "must lie within the robot's travel"),
])
def test_the_bench_refuses_limits_that_switch_its_safety_off(bench_file, overrides, message):
    from tunekit.procedures.apply import load_bench

    with pytest.raises(TunekitError, match=message):
        load_bench(bench_file, overrides)


def test_the_bench_class_refuses_non_finite_limits_given_in_python(loop):
    from tunekit.hardware.bench import Bench

    table = loop.bench_table(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False)
    for key, value in (("screw_low", float("-inf")), ("screw_high", [3.0, float("nan")]), ("max_move", float("inf"))):
        with pytest.raises(TunekitError, match=f"{key} = .* must be finite"):
            Bench(vna=table["vna"], robot=table["robot"], **{key: value})


def test_the_journal_and_the_report_hold_valid_json_without_nan(tmp_path):
    from tunekit.hardware.journal import Journal

    journal = Journal(tmp_path / "j", fsync=False)
    journal.record("note", margin_db=float("nan"), positions=np.array([np.inf, 1.0]))
    journal.close()
    line = (tmp_path / "j" / "journal.jsonl").read_text().splitlines()[-1]
    record = json.loads(line, parse_constant=lambda name: pytest.fail(f"{name} in the journal"))
    assert record["margin_db"] is None and record["positions"] == [None, 1.0]


def test_an_apply_killed_with_sigkill_leaves_a_report_that_resume_finishes(run_dir, bench_file, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from tunekit.procedures.apply import apply

    out = tmp_path / "killed"
    root = Path(__file__).resolve().parents[2]
    child = subprocess.Popen([sys.executable, "-m", "tunekit", "apply", str(run_dir), "--bench", str(bench_file),
                              "--out", str(out)], env={**os.environ, "PYTHONPATH": str(root)},
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and child.poll() is None:
            if (out / "report.json").exists() and json.loads((out / "report.json").read_text()).get("steps", 0) >= 1:
                break
            time.sleep(0.05)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    report = json.loads((out / "report.json").read_text())
    assert report["status"] in ("running", "tuned") and "--resume" in report.get("resume", "--resume")
    if report["status"] == "running":  # killed before it had tuned the unit: resume goes on from the journal
        result = apply(run_dir, bench_file, out=out, resume=True)
        assert result.status == "tuned" and result.report["sessions"] == 2
        assert result.steps >= report["steps"]


def test_resume_stops_when_the_robot_stands_elsewhere_than_the_journal_left_it(run_dir, bench_file, loop, tmp_path):
    from tunekit.procedures.apply import apply
    from tunekit.hardware.errors import BenchConfigError
    from tunekit.hardware.serial_robot import SerialRobot

    out = tmp_path / "restarted"
    first = apply(run_dir, bench_file, out=out, max_steps=2)
    assert first.status == "budget"
    robot = SerialRobot(**{k: v for k, v in loop.bench_table(robot=FAST_ROBOT)["robot"].items() if k != "kind"})
    robot.connect()
    robot.move(np.array([0.8, -0.5]))  # the unit moved behind the journal's back (a restart, a hand)
    robot.close()
    with pytest.raises(BenchConfigError, match=r"other screw positions than the journal's last ones \(R1: journal"):
        apply(run_dir, bench_file, out=out, max_steps=6, resume=True)
    with pytest.raises(BenchConfigError, match="other screw positions"):  # and again: the report kept the journal's
        apply(run_dir, bench_file, out=out, max_steps=6, resume=True)
