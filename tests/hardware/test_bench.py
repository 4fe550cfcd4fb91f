"""The bench: safety layer, dry runs, journal, and the one-unit filter model an env runs on."""

import numpy as np
import pytest
import torch

from tunekit.errors import RecipeError, TunekitError
from tunekit.filters.presets import PRESETS
from tunekit.hardware.errors import SoftLimitError
from tunekit.hardware.journal import journal_dataset, read_journal


def records(bench, type_=None):
    out = read_journal(bench.journal.folder)
    return [r for r in out if type_ is None or r["type"] == type_]


def test_a_measurement_is_the_units_response_at_the_robots_positions(bench, loop, easy2):
    sweep = bench.measure()
    expected = easy2.measure(torch.tensor(loop.screws()[None]), loop.unit.units)
    np.testing.assert_allclose(sweep.s11, expected.s11[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(sweep.s21, expected.s21[0].numpy(), atol=1e-6)


def test_each_step_moves_at_most_max_move(bench, loop):
    before = bench.positions()
    record = bench.move(np.array([0.9, -0.1]))
    np.testing.assert_allclose(record["applied"], [0.25, -0.1], atol=1e-9)
    assert record["limited"] == [True, False]
    np.testing.assert_allclose(loop.screws(), before + [0.25, -0.1], atol=1e-5)


def test_soft_limits_hold_whatever_the_agent_asks(make_bench, loop):
    bench = make_bench(screw_high=[1.5, 3.0], max_move=1.0)
    for _ in range(6):
        bench.move(np.array([1.0, 0.0]))
    assert loop.screws()[0] == pytest.approx(1.5, abs=1e-5)
    assert records(bench, "move")[-1]["limited"] == [True, False]


def test_on_limit_stop_refuses_the_move(make_bench, loop):
    bench = make_bench(screw_high=1.0, on_limit="stop", max_move=3.0)
    before = loop.screws()
    with pytest.raises(SoftLimitError, match=r"R1 to \+.*limits \[-3, 1\].*nothing moved"):
        bench.move(np.array([3.0, 0.0]))
    np.testing.assert_allclose(loop.screws(), before)


def test_non_finite_moves_are_refused(bench, loop):
    before = loop.screws()
    with pytest.raises(SoftLimitError, match="non-finite.*R2"):
        bench.move(np.array([0.1, np.nan]))
    np.testing.assert_allclose(loop.screws(), before)


def test_dry_run_records_moves_and_sends_none(make_bench, loop):
    bench = make_bench(dry_run=True)
    printed = []
    bench.on_move = printed.append
    lines = len(loop.robot.lines)
    before = loop.screws()
    bench.move(np.array([0.2, 0.2]))
    bench.move(np.array([0.2, 0.2]))
    assert len(loop.robot.lines) == lines
    np.testing.assert_allclose(loop.screws(), before)
    np.testing.assert_allclose(bench.positions(), before + 0.4, atol=1e-5)
    assert [p["command"] for p in printed] == ["G91 G0 X36.000 Y36.000"] * 2
    assert all(r["dry_run"] for r in records(bench, "move"))


def test_the_journal_holds_every_move_and_measurement(bench, tmp_path):
    bench.measure()
    for step in range(3):
        bench.move(np.array([0.1, -0.05]))
        bench.measure()
    journal = records(bench)
    assert [r["type"] for r in journal] == ["session"] + ["measure"] + ["moving", "move", "measure"] * 3
    assert [r["seq"] for r in journal] == list(range(1, 12))
    session = journal[0]
    assert session["vna"]["dialect"] == "rohde-schwarz" and session["robot"]["axes"] == ["X", "Y"]
    measure = journal[-1]
    spec_db = PRESETS["easy-2"]["return_loss_db"]  # the loopback simulates easy-2
    assert measure["margin_db"] == pytest.approx(measure["worst_return_loss_db"] - spec_db)
    text = (bench.journal.folder / measure["touchstone"]).read_text()
    assert text.startswith("!Parameters = {R1=")

    # the Touchstone folder imports as measured pairs, and so does the journal itself
    from tunekit.data.importers import import_touchstone

    imported = import_touchstone(bench.journal.folder / "touchstone")
    assert imported.num_pairs == 4 and imported.s21 is not None
    data = journal_dataset(bench.journal.folder, tmp_path / "bench.h5")
    assert data.num_pairs == 4 and data.screw_names == ["R1", "R2"]
    np.testing.assert_allclose(data.screws[-1], measure["positions"])


def test_a_resumed_journal_goes_on_numbering(make_bench, bench):
    bench.measure()
    bench.close()
    again = make_bench()
    again.measure()
    journal = read_journal(again.journal.folder)
    assert [r["seq"] for r in journal] == list(range(1, len(journal) + 1))
    assert journal[-2]["type"] == "session" and journal[-2]["resumed"] is True


def test_interrupt_during_a_move_stops_the_robot(bench, loop, monkeypatch):
    loop.robot.rate = 50.0  # slow enough to interrupt

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(bench.robot, "wait_idle", interrupted)
    with pytest.raises(KeyboardInterrupt):
        bench.move(np.array([0.25, 0.0]))
    assert not loop.robot._queue and loop.robot.state == "Idle"  # feed hold, then flushed
    assert records(bench)[-1]["type"] == "stop" and records(bench)[-1]["reason"] == "interrupt"


# -- the bench as a filter model ------------------------------------------------------------------


def test_a_bench_is_a_filter_model_with_one_unit(bench, loop):
    model = bench.filter_model()
    assert model.num_screws == 2 and model.screw_names == ["R1", "R2"]
    assert model.units([7]).batch_size == torch.Size([1])
    with pytest.raises(TunekitError, match="one unit"):
        model.units([1, 2])
    here = torch.tensor(loop.screws()[None])
    sweep = model.measure(here, model.units([0]))
    assert sweep.s11.shape == (1, model.frequencies_mhz.shape[0]) and sweep.s11.dtype == torch.complex64
    model.measure(here + torch.tensor([[0.1, 0.0]]), model.units([0]))
    np.testing.assert_allclose(loop.screws(), here[0].numpy() + [0.1, 0.0], atol=1e-5)


def test_a_reset_starts_where_the_unit_stands_or_drives_there(bench, loop):
    current = bench.filter_model(reset_to="current")
    here = loop.screws()
    current.measure(torch.tensor([[2.5, -2.5]]), current.units([0]))  # a reset's random start
    np.testing.assert_allclose(loop.screws(), here)  # nothing moved: the frame re-anchored
    current.measure(torch.tensor([[2.6, -2.5]]), current.units([0]))
    np.testing.assert_allclose(loop.screws(), here + [0.1, 0.0], atol=1e-5)

    target = bench.filter_model(reset_to="target")
    target.measure(torch.tensor([[1.0, 1.0]]), target.units([0]))
    np.testing.assert_allclose(loop.screws(), [1.0, 1.0], atol=1e-5)
    moves = records(bench, "move")[-4:]
    assert all(np.max(np.abs(m["applied"])) <= 0.25 + 1e-9 for m in moves)


def test_an_environment_and_a_classical_tuner_run_on_the_bench(bench, loop):
    from tunekit.agents.base import EnvInfo
    from tunekit.agents.classical import CoordinateSearch
    from tunekit.env.tuning_env import TuningEnv
    from tunekit.observations.s11 import S11Db

    model = bench.filter_model()
    env = TuningEnv(model, S11Db(), {}, {"num_envs": 1, "max_steps": 6, "randomize_units": False}, auto_reset=False)
    agent = CoordinateSearch()
    agent.setup(EnvInfo(1, 2, env.observation.dim, model.frequencies_mhz.shape[0], 6, 0.25,
                        -torch.ones(2), torch.ones(2), torch.device("cpu")), seed=0)
    agent.reset(torch.tensor([0]))
    obs = env.get_observations()
    start = loop.screws()
    for _ in range(4):
        obs, reward, done, extras = env.step(agent.act(obs))
    assert model.measurements == 5
    assert not np.allclose(loop.screws(), start)
    np.testing.assert_allclose(loop.screws() - model.offset, env.screws[0].numpy(), atol=1e-4)


# -- recipe validation of [hardware] ----------------------------------------------------------


def test_hardware_tables_validate_with_their_parts(fresh_plugins):
    from tunekit.recipe import recipe_from_dict

    good = {"hardware": {"kind": "bench", "vna": {"kind": "scpi-vna", "resource": "TCPIP::10.0.0.2::5025::SOCKET"},
                         "robot": {"kind": "serial-robot", "url": "/dev/ttyUSB0"}}}
    recipe = recipe_from_dict(good)
    assert recipe.component("hardware").params.vna["dialect"] == "rohde-schwarz"
    bad = {"hardware": {"kind": "bench", "vna": {"kind": "serial-robot", "url": "x"},
                        "robot": {"kind": "serial-robot", "urll": "x"}}}
    with pytest.raises(RecipeError) as info:
        recipe_from_dict(bad)
    text = str(info.value)
    assert "'serial-robot' is not a vna" in text and "urll" in text and "did you mean 'url'" in text
