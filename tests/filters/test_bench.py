"""Bench effects: backlash, hysteresis, positioning error, drift, trace noise, phase loading, and the
env that holds their state and judges success on the measured sweep."""

import math

import pytest
import torch

from tunekit.env import TuningEnv, seeding
from tunekit.filters import bench
from tunekit.filters.base import Sweep
from tunekit.filters.bench import BenchEffects
from tunekit.filters.coupling_matrix import CouplingMatrixFilter, FilterParameterError
from tunekit.observations import S11Db
from tunekit.rewards import Goal

BENCH = dict(backlash=0.05, hysteresis=0.02, positioning_error=0.02, drift_mhz=0.005, noise_db=0.05,
             noise_deg=0.3, port_phase_deg=(30.0, -45.0), cable_delay_ns=(2.5, 3.0))
KEYS = torch.arange(5, dtype=torch.int64)


def _advance(state, before, after, effects, keys=KEYS[:1]):
    return bench.advance(state, torch.tensor(before, dtype=torch.float64), torch.tensor(after, dtype=torch.float64), effects, keys)


def test_backlash_loses_travel_on_a_reversal_and_carries_the_play_over():
    effects = BenchEffects(backlash=0.2)
    state = bench.initial_state(torch.tensor([[0.0]], dtype=torch.float64))
    state = _advance(state, [[0.0]], [[1.0]], effects)
    assert float(state["actual"]) == pytest.approx(0.9)  # lags half the play behind the command
    state = _advance(state, [[1.0]], [[0.85]], effects)  # a reversal smaller than the play: nothing moves
    assert float(state["actual"]) == pytest.approx(0.9)
    state = _advance(state, [[0.85]], [[0.6]], effects)  # the rest of the play, then 0.15 of motion
    assert float(state["actual"]) == pytest.approx(0.7)
    state = _advance(state, [[0.6]], [[0.4]], effects)  # same direction: follows one for one
    assert float(state["actual"]) == pytest.approx(0.5)


def test_hysteresis_offsets_the_electrical_position_against_the_last_move():
    effects = BenchEffects(hysteresis=0.03)
    state = bench.initial_state(torch.zeros(1, 2, dtype=torch.float64))
    assert torch.equal(bench.electrical_positions(state, effects), torch.zeros(1, 2, dtype=torch.float64))
    state = _advance(state, [[0.0, 0.0]], [[0.5, -0.5]], effects)
    assert bench.electrical_positions(state, effects)[0].tolist() == pytest.approx([0.47, -0.47])
    state = _advance(state, [[0.5, -0.5]], [[0.5, -0.25]], effects)  # screw 0 keeps its direction, 1 reverses
    assert bench.electrical_positions(state, effects)[0].tolist() == pytest.approx([0.47, -0.28])


def test_positioning_error_is_redrawn_only_for_moved_screws_with_its_spread_and_is_seeded():
    effects = BenchEffects(positioning_error=0.02)
    n = 4000
    keys = torch.arange(n, dtype=torch.int64) * 7919
    state = bench.initial_state(torch.zeros(n, 2, dtype=torch.float64))
    moved = bench.advance(state, torch.zeros(n, 2, dtype=torch.float64),
                          torch.tensor([[0.25, 0.0]], dtype=torch.float64).expand(n, 2), effects, keys)
    error = moved["error"]
    assert torch.equal(error[:, 1], torch.zeros(n, dtype=torch.float64))
    assert float(error[:, 0].std()) == pytest.approx(0.02, rel=0.05)
    assert abs(float(error[:, 0].mean())) < 0.002
    again = bench.advance(state, torch.zeros(n, 2, dtype=torch.float64),
                          torch.tensor([[0.25, 0.0]], dtype=torch.float64).expand(n, 2), effects, keys)
    assert torch.equal(again["error"], error)


def _sweep(n=3, points=101):
    f = torch.linspace(700.0, 780.0, points, dtype=torch.float64)
    phase = torch.linspace(0, 3, points, dtype=torch.float64)
    s11 = torch.polar(torch.full((n, points), 0.3, dtype=torch.float64), phase.expand(n, points))
    s21 = torch.polar(torch.full((n, points), 0.9, dtype=torch.float64), -phase.expand(n, points))
    return Sweep(f, s11, s21, s11.clone())


def test_phase_loading_and_cable_delay_follow_the_de_embedding_formula():
    effects = BenchEffects(port_phase_deg=(30.0, -45.0), cable_delay_ns=(2.5, 3.0))
    clean = _sweep()
    state = bench.initial_state(torch.zeros(3, 1, dtype=torch.float64))
    measured = bench.measured_sweep(clean, state, effects, KEYS[:3])
    w = 2 * math.pi * clean.frequencies_mhz * 1e6  # rad/s
    t1, t2, tau1, tau2 = math.radians(30), math.radians(-45), 2.5e-9, 3.0e-9
    expected = {
        "s11": clean.s11 * torch.exp(-1j * (2 * t1 + 2 * tau1 * w)),
        "s22": clean.s22 * torch.exp(-1j * (2 * t2 + 2 * tau2 * w)),
        "s21": clean.s21 * torch.exp(-1j * (t1 + t2 + (tau1 + tau2) * w)),
    }
    for name, want in expected.items():
        torch.testing.assert_close(getattr(measured, name), want, rtol=1e-12, atol=1e-12)


def test_trace_noise_has_its_spread_in_db_and_degrees_and_repeats_per_key():
    effects = BenchEffects(noise_db=0.05, noise_deg=0.3)
    clean = _sweep(n=40, points=201)
    state = bench.initial_state(torch.zeros(40, 1, dtype=torch.float64))
    keys = torch.arange(40, dtype=torch.int64)
    measured = bench.measured_sweep(clean, state, effects, keys)
    ratio = measured.s11 / clean.s11
    assert float((20 * torch.log10(ratio.abs())).std()) == pytest.approx(0.05, rel=0.05)
    assert float(torch.rad2deg(ratio.angle()).std()) == pytest.approx(0.3, rel=0.05)
    s21_ratio = measured.s21 / clean.s21
    assert not torch.allclose(s21_ratio, ratio)  # each trace has its own noise
    assert torch.equal(bench.measured_sweep(clean, state, effects, keys).s11, measured.s11)
    assert not torch.equal(bench.measured_sweep(clean, state, effects, keys + 1).s11, measured.s11)


def test_drift_shifts_the_whole_response_in_frequency():
    clean = _sweep(n=2)
    step = float(clean.frequencies_mhz[1] - clean.frequencies_mhz[0])
    shifted = bench.shift_frequency(clean.s11, clean.frequencies_mhz, torch.tensor([3 * step, -2 * step], dtype=torch.float64))
    torch.testing.assert_close(shifted[0, 3:], clean.s11[0, :-3])
    torch.testing.assert_close(shifted[1, :-2], clean.s11[1, 2:])
    torch.testing.assert_close(shifted[0, :3], clean.s11[0, :1].expand(3))  # held beyond the sweep
    state = bench.initial_state(torch.zeros(4000, 1, dtype=torch.float64))
    for _ in range(4):
        state = bench.advance(state, state["actual"], state["actual"], BenchEffects(drift_mhz=0.01),
                              torch.arange(4000, dtype=torch.int64) * 31 + int(state["measurements"][0]))
    assert float(state["drift_mhz"].std()) == pytest.approx(0.01 * 2, rel=0.05)  # a random walk: sqrt(4) steps


def test_bench_parameters_are_validated_with_their_key():
    with pytest.raises(FilterParameterError, match=r"filter\.bench\.noise_db"):
        CouplingMatrixFilter(bench={"noise_db": -0.1})
    with pytest.raises(FilterParameterError, match=r"filter\.bench\.backlsh"):
        CouplingMatrixFilter(bench={"backlsh": 0.1})
    assert CouplingMatrixFilter().bench_effects is None
    assert not BenchEffects().enabled


def _env(model, **kwargs):
    settings = {"num_envs": kwargs.pop("num_envs", 6), "max_steps": 40}
    return TuningEnv(model, S11Db(), {"goal": (1.0, Goal())}, settings, seed=3, **kwargs)


def test_a_bench_env_judges_success_on_the_measured_sweep():
    model = CouplingMatrixFilter(bench={"noise_db": 0.5, "port_phase_deg": (20.0, 10.0)}, dtype="float64")
    env = _env(model, auto_reset=False)
    env.step(torch.zeros(6, 4))
    clean = model.measure(env.screws, env.units)
    keys = seeding.measurement_keys(3, env.env_ids, env.episode_count, env.bench_state["measurements"])
    measured = bench.measured_sweep(clean, env.bench_state, model.bench_effects, keys)
    torch.testing.assert_close(env._margin, model.spec.margin_db(measured))
    assert not torch.allclose(env._margin, model.spec.margin_db(clean))


def test_bench_episodes_are_the_same_whatever_the_batch_and_resume_bit_for_bit():
    model = CouplingMatrixFilter(bench=BENCH, dtype="float64")
    batch, single = _env(model), _env(model, num_envs=1, first_env_id=4)
    generator = torch.Generator().manual_seed(0)
    for _ in range(45):  # across an auto-reset
        actions = torch.rand(6, 4, generator=generator) * 2 - 1
        obs, *_ = batch.step(actions)
        one, *_ = single.step(actions[4:5])
        torch.testing.assert_close(obs["s11_db"][4:5], one["s11_db"], rtol=0, atol=1e-4)  # float32 obs
    assert not torch.equal(batch.bench_state["actual"], batch.screws)  # backlash: actual lags the command
    resumed = _env(model)
    resumed.load_state_dict(batch.state_dict())
    actions = torch.rand(6, 4, generator=generator) * 2 - 1
    assert torch.equal(batch.step(actions)[0]["s11_db"], resumed.step(actions)[0]["s11_db"])


def test_no_bench_leaves_the_env_as_it_was():
    env = _env(CouplingMatrixFilter(bench={"noise_db": 0.0}))
    assert env.bench is None and env.bench_state is None


def test_a_finished_env_keeps_its_last_bench_measurement():
    model = CouplingMatrixFilter(bench={"noise_db": 0.2, "drift_mhz": 0.05})
    env = _env(model, auto_reset=False)
    tuned = env.tuned_screws()
    env.step(((tuned - env.screws) / env.step_size).clamp(-1, 1))
    for _ in range(30):
        env.step(((tuned - env.screws) / env.step_size).clamp(-1, 1))
        if bool(env.finished.any()):
            break
    done = env.finished.clone()
    assert bool(done.any())
    stats = env.episode_stats()
    state = env.bench_state.clone()
    for _ in range(3):
        env.step(torch.zeros(6, 4))
    after = env.episode_stats()
    assert torch.equal(after["margin_db"][done], stats["margin_db"][done])
    assert bool((after["margin_db"][done] >= 0).all())  # a success stays a success in its figures
    assert torch.equal(env.bench_state["drift_mhz"][done], state["drift_mhz"][done])


def test_on_a_bench_the_oracle_tunes_that_bench_and_stops_where_its_own_moves_would():
    # the z*-aware oracle's steps on a bench are those of its straight line through the bench's
    # screw errors, judged on the measured sweep: stepping the env with oracle_action finishes in
    # the same number of moves, well before reaching z* exactly
    model = CouplingMatrixFilter(bench=BENCH, dtype="float64")
    env = _env(model, num_envs=64, auto_reset=False)
    oracle, to_zstar = env.oracle_steps(), env.steps_to_zstar()
    assert oracle.double().mean() < to_zstar.double().mean() - 1.0
    moves = torch.zeros(64, dtype=torch.int64)
    for _ in range(int(to_zstar.max())):
        moves += (~env.finished).long()
        env.step(env.oracle_action())
    finished_at = torch.where(env.succeeded, moves, to_zstar)
    assert (finished_at == oracle).double().mean() >= 0.95
    # a bench that leaves |S| alone (phase loading, cable delay) leaves the oracle as it was
    phase_only = _env(CouplingMatrixFilter(bench={"port_phase_deg": (30.0, -45.0), "cable_delay_ns": (2.5, 3.0)},
                                           dtype="float64"), num_envs=64)
    assert torch.equal(phase_only.oracle_steps(), _env(CouplingMatrixFilter(dtype="float64"), num_envs=64).oracle_steps())
