"""A bench never reports a unit tuned when it is not, and never drops a move.

The spec is judged in float64 on the grid the VNA was told to sweep, with the instrument's state
read back; every move the policy asks for is made (split when wider than max_move) or refused
with a reason; a verification sweep with a guard band decides the verdict; the fixture a
phase-reading policy trained behind is compared with the bench's.
"""

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tunekit.hardware.errors import BenchConfigError, SoftLimitError, VnaStateError
from tunekit.hardware.loopback import LoopbackBench, LoopbackUnit, ScpiVnaServer
from tunekit.hardware.scpi_vna import ScpiVna

from .conftest import FAST_ROBOT, FAST_VNA


@pytest.fixture(scope="module")
def chebyshev6():
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    return CouplingMatrixFilter(preset="chebyshev-6", dtype="float64", coupling_screws=False)


def vna_on(server, **params):
    return ScpiVna(f"TCPIP::127.0.0.1::{server.port}::SOCKET", **{**FAST_VNA, **params})


@pytest.fixture
def server(chebyshev6):
    unit = LoopbackUnit(chebyshev6, unit_seed=2, screws=lambda: np.zeros(chebyshev6.num_screws))
    with ScpiVnaServer(unit, lifetime_s=30) as running:
        yield running


# -- the grid -------------------------------------------------------------------------------------


@pytest.mark.parametrize("dialect", ["rohde-schwarz", "keysight-ena", "keysight-pna"])
def test_the_sweep_grid_is_the_commanded_one_in_float64_whatever_the_trace_precision(server, chebyshev6, dialect):
    # REAL,32 turns 1805 MHz into 1804.999936 MHz, just outside the passband edge
    grid = chebyshev6.frequencies_mhz.numpy()
    server.persona = dialect
    vna = vna_on(server, dialect=dialect, bits=32, start_mhz=float(grid[0]), stop_mhz=float(grid[-1]), points=len(grid))
    try:
        vna.connect()
        sweep = vna.measure()
    finally:
        vna.close()
    assert sweep.frequencies_mhz.dtype == np.float64
    np.testing.assert_array_equal(sweep.frequencies_mhz, np.linspace(grid[0], grid[-1], len(grid)))
    assert 1805.0 in sweep.frequencies_mhz.tolist()  # the lower band edge is judged
    assert float(np.float32(1805e6)) == 1804999936.0  # what a REAL,32 stimulus would have said
    assert vna.state["sweep_type"] == "LIN" and vna.state["grid_error_hz"] < 1e-3


def test_a_vna_left_in_a_log_sweep_is_set_to_linear(chebyshev6):
    unit = LoopbackUnit(chebyshev6, unit_seed=2, screws=lambda: np.zeros(chebyshev6.num_screws))
    server = ScpiVnaServer(unit, lifetime_s=30)
    server.power_on_sweep_type = "LOG"
    server.reset()
    with server:
        vna = vna_on(server, start_mhz=1767.5, stop_mhz=1917.5, points=201)
        try:
            vna.connect()
        finally:
            vna.close()
        assert server.sweep_type == "LIN" and vna.state["sweep_type"] == "LIN"


def test_a_vna_that_keeps_its_log_sweep_stops_with_both_grids_named(server):
    server.sweep_type, server.sweep_type_locked = "LOG", True
    vna = vna_on(server, start_mhz=1767.5, stop_mhz=1917.5, points=201)
    with pytest.raises(VnaStateError, match=r"sweep type: asked LIN, the instrument reads back LOG.*frequency grid: asked"):
        vna.connect()
    vna.close()


def test_an_if_bandwidth_the_instrument_rounds_stops_with_the_value_it_took(server):
    server.round_if_bandwidth = True
    vna = vna_on(server, if_bandwidth_hz=1200.0)
    with pytest.raises(VnaStateError, match=r"IF bandwidth: asked 1200.0, the instrument reads back 1500.0"):
        vna.connect()
    vna.close()
    accepted = vna_on(server, if_bandwidth_hz=1500.0)
    accepted.connect()
    accepted.close()
    assert accepted.state["if_bandwidth_hz"] == 1500.0


def test_the_correction_state_is_reported_and_can_be_required(server):
    server.correction = False
    vna = vna_on(server)
    vna.connect()
    vna.close()
    assert vna.describe()["state"]["correction"] is False
    strict = vna_on(server, require_correction=True)
    with pytest.raises(VnaStateError, match=r"error correction is off on channel 1"):
        strict.connect()
    strict.close()


def test_a_grid_changed_on_the_instrument_is_caught_by_the_next_state_check(server):
    vna = vna_on(server, start_mhz=1767.5, stop_mhz=1917.5, points=201)
    vna.connect()
    try:
        server.start_hz = 1767.0e6  # someone turns the knob
        with pytest.raises(VnaStateError, match=r"frequency grid: asked 1767.500000 MHz at point 0"):
            vna.check_state()
    finally:
        vna.close()


# -- moves ----------------------------------------------------------------------------------------


@pytest.fixture
def easy_loop(easy2):
    with LoopbackBench(filter_model=easy2, unit_seed=3, start=[0.3, -0.6], lifetime_s=60) as loopback:
        yield loopback


def bench_on(loop, **bench):
    b = loop.bench(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False, **bench)
    b.resolve_spec()
    b.connect()
    return b


def test_full_float32_steps_against_the_robots_readback_are_all_made(easy_loop):
    # a step of exactly max_move computed in float32 comes out a few 1e-7 over it
    bench = bench_on(easy_loop)
    model = bench.filter_model(dtype=torch.float32)
    try:
        rng = np.random.default_rng(0)
        z = torch.full((1, 2), 0.1, dtype=torch.float32)
        model.measure(z, model.units([0]))
        for _ in range(40):
            step = rng.choice([-0.25, 0.25], size=2)
            step = torch.as_tensor(np.where(np.abs(z[0].numpy() + step) > 1.5, -step, step)[None], dtype=torch.float32)
            before = easy_loop.screws()
            z = z + step
            model.measure(z, model.units([0]))
            made = easy_loop.screws() - before
            np.testing.assert_allclose(made, step[0].double().numpy(), atol=2 * bench.move_tolerance.max())
            assert len(model.last_moves) == 1 and not np.any(model.last_moves[0]["limited"])
    finally:
        bench.close()


def test_a_step_wider_than_max_move_is_split_into_moves_each_journaled(easy_loop, tmp_path):
    from tunekit.hardware.journal import read_journal

    bench = bench_on(easy_loop, max_move=0.1, journal=str(tmp_path / "journal"))
    model = bench.filter_model(dtype=torch.float32)
    try:
        model.measure(torch.zeros(1, 2), model.units([0]))
        before = easy_loop.screws()
        model.measure(torch.tensor([[0.25, -0.25]]), model.units([0]))
        assert len(model.last_moves) == 3
        assert all(np.all(np.abs(m["applied"]) <= 0.1 + 1e-12) for m in model.last_moves)
        np.testing.assert_allclose(easy_loop.screws() - before, [0.25, -0.25], atol=2 * bench.move_tolerance.max())
    finally:
        bench.close()
    notes = [r for r in read_journal(tmp_path / "journal") if r["type"] == "note" and "split" in r.get("text", "")]
    assert notes and "3 moves" in notes[0]["text"]


def test_a_step_wider_than_max_move_is_refused_with_the_numbers_when_asked(easy_loop):
    bench = bench_on(easy_loop, max_move=0.1, wide_steps="refuse")
    try:
        with pytest.raises(SoftLimitError, match=r"R1 \+0.2500 \(max_move 0.1\)"):
            bench.moves_for(np.array([0.25, 0.0]))
    finally:
        bench.close()


def test_a_move_the_robot_does_not_make_is_an_error_not_a_silent_drop(easy_loop):
    from tunekit.hardware.errors import RobotError

    bench = bench_on(easy_loop)
    try:
        real_move = bench.robot.move

        def slipping(deltas):  # the controller acknowledges, the screw stays where it was
            result = real_move(np.zeros_like(deltas))
            return result

        bench.robot.move = slipping
        with pytest.raises(RobotError, match=r"did not make the move"):
            bench.move(np.array([0.2, 0.0]))
    finally:
        bench.close()


# -- the verdict ----------------------------------------------------------------------------------


@pytest.fixture
def detuned_loop(easy2):
    with LoopbackBench(filter_model=easy2, unit_seed=3, start=[-1.5, 1.8], lifetime_s=60) as loopback:
        yield loopback


def bench_file_of(loop, path, **bench):
    import tomli_w

    table = loop.bench_table(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False, **bench)
    for key in ("passband_mhz", "return_loss_db"):
        table.pop(key)
    path.write_text(tomli_w.dumps({"hardware": table}))
    return path


@pytest.fixture
def search_run(make_run):
    return make_run("search", {
        "filter": {"kind": "coupling-matrix", "preset": "easy-2", "dtype": "float64"},
        "observation": {"kind": "s11-db"}, "agent": {"kind": "coordinate-search", "objective": "worst"},
        "env": {"max_steps": 80},
    })


def true_margin(loop) -> float:
    """The unit's margin computed by the simulator itself at the robot's positions, float64."""
    model = loop.model
    sweep = model.measure(torch.as_tensor(loop.screws()[None]), model.units(torch.tensor([loop.unit.unit_seed])))
    return float(model.spec.margin_db(sweep)[0])


def test_apply_tunes_to_the_guard_band_and_the_verification_sweep_decides(search_run, detuned_loop, tmp_path):
    from tunekit.procedures.apply import apply

    result = apply(search_run, bench_file_of(detuned_loop, tmp_path / "bench.toml"), out=tmp_path / "out", margin_db=1.0)
    verification = result.report["verification"]
    assert result.status == "tuned" and verification["margin_db"] >= 1.0 and result.report["passed"]
    assert verification["vna_state"]["sweep_type"] == "LIN"
    assert true_margin(detuned_loop) == pytest.approx(verification["margin_db"], abs=1e-4)
    assert all(row["margin_db"] < 1.0 for row in result.report["history"][:-1])  # it went on past the spec itself
    assert "verification sweep" in (tmp_path / "out" / "report.md").read_text()
    import skrf  # the final Touchstone (the verification sweep) is on the commanded grid, no float32 artefacts

    written = skrf.Network(str(tmp_path / "out" / "final.s2p")).f
    np.testing.assert_allclose(written, np.linspace(723e6, 755e6, 101), rtol=0, atol=1e-3)


def test_a_unit_that_meets_the_spec_but_not_the_guard_band_is_marginal(search_run, detuned_loop, tmp_path):
    from tunekit.procedures.apply import apply

    first = apply(search_run, bench_file_of(detuned_loop, tmp_path / "bench.toml"), out=tmp_path / "a", margin_db=0.0)
    assert first.status == "tuned"
    margin = first.margin_db
    again = apply(search_run, tmp_path / "bench.toml", out=tmp_path / "b", margin_db=margin + 5.0, max_steps=1)
    assert again.status == "marginal" and again.report["passed"] and 0 <= again.margin_db < margin + 5.0


def test_an_apply_with_a_grid_off_the_commanded_one_stops_before_any_move(search_run, detuned_loop, tmp_path):
    from tunekit.procedures.apply import apply

    detuned_loop.vna.sweep_type_locked = True
    detuned_loop.vna.sweep_type = "LOG"
    before = detuned_loop.screws()
    with pytest.raises(VnaStateError, match="sweep type"):
        apply(search_run, bench_file_of(detuned_loop, tmp_path / "bench.toml"), out=tmp_path / "out")
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["status"] == "fault" and "passed" not in report
    np.testing.assert_array_equal(detuned_loop.screws(), before)


def test_a_max_move_below_the_policy_step_splits_or_refuses_before_the_first_move(search_run, detuned_loop, tmp_path):
    from tunekit.procedures.apply import apply

    bench = bench_file_of(detuned_loop, tmp_path / "split.toml", max_move=0.1)
    result = apply(search_run, bench, out=tmp_path / "split", max_steps=3)
    assert any("moves of at most max_move" in note for note in result.report["notes"])
    assert all(row["moves"] in (0, 3) for row in result.report["history"])
    before = detuned_loop.screws()
    with pytest.raises(BenchConfigError, match=r"up to 0.25 per step.*max_move R1 0.1, R2 0.1"):
        apply(search_run, bench_file_of(detuned_loop, tmp_path / "refuse.toml", max_move=0.1, wide_steps="refuse"),
              out=tmp_path / "refuse")
    np.testing.assert_array_equal(detuned_loop.screws(), before)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(offsets=st.lists(st.floats(-0.4, 0.4), min_size=6, max_size=6), unit=st.integers(0, 199),
       bits=st.sampled_from([32, 64]), dialect=st.sampled_from(["rohde-schwarz", "keysight-ena", "keysight-pna"]))
def test_no_verdict_passes_a_sweep_that_fails_the_spec_at_any_commanded_frequency(chebyshev6, offsets, unit, bits, dialect):
    # units near their tuned screws, many right at the edge of the spec; the ground truth is the
    # simulator's own float64 margin on the commanded grid (its edge points 1805 and 1880 MHz included)
    from tunekit.procedures.apply import verify

    units = chebyshev6.units(torch.tensor([unit]))
    positions = chebyshev6.tuned_screws(units)[0].numpy() + 0.75 * np.asarray(offsets)  # ~2/3 of them pass
    with LoopbackBench(filter_model=chebyshev6, unit_seed=unit, start=positions, persona=dialect, lifetime_s=30) as loop:
        bench = loop.bench(vna={**FAST_VNA, "bits": bits, "dialect": dialect}, robot=FAST_ROBOT, fsync=False)
        grid = chebyshev6.frequencies_mhz.numpy()
        bench.vna.use_grid(float(grid[0]), float(grid[-1]), len(grid))
        spec = bench.resolve_spec(chebyshev6.spec)
        bench.connect()
        try:
            model = bench.filter_model(spec=spec, dtype=torch.float64)
            verdict = verify(bench, model, spec, margin_db=0.0)
        finally:
            bench.close()
        truth = chebyshev6.spec.margin_db(chebyshev6.measure(torch.as_tensor(loop.screws()[None]), units))
    assert verdict["passed"] == bool(truth[0] >= 0) or abs(float(truth[0])) < 1e-5  # REAL,32 traces: 1e-6 of rounding
    if verdict["passed"]:
        assert float(truth[0]) > -1e-5


class OnePointShort(LoopbackUnit):
    """A DUT whose S11 is -30 dB everywhere but at one frequency, where it is -(spec - excess) dB."""

    def __init__(self, model, frequency_mhz: float, excess_db: float):
        super().__init__(model, 0, lambda: np.zeros(model.num_screws))
        self.frequency_mhz, self.excess_db = frequency_mhz, excess_db

    def sweep(self, frequencies_mhz):
        s11 = np.full(frequencies_mhz.shape, 10 ** (-30 / 20), dtype=np.complex128)
        at = np.argmin(np.abs(frequencies_mhz - self.frequency_mhz))
        s11[at] = 10 ** (-(self.model.spec.return_loss_db - self.excess_db) / 20)
        return {"S11": s11, "S21": np.sqrt(1 - np.abs(s11) ** 2), "S12": np.sqrt(1 - np.abs(s11) ** 2), "S22": s11}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.one_of(st.sampled_from(["lower edge", "upper edge"]), st.floats(0.0, 1.0)),
       excess_db=st.floats(0.001, 3.0), bits=st.sampled_from([32, 64]),
       dialect=st.sampled_from(["rohde-schwarz", "keysight-ena", "keysight-pna"]))
def test_a_sweep_failing_at_one_commanded_frequency_edges_included_is_never_passed(chebyshev6, where, excess_db, bits, dialect):
    from tunekit.procedures.apply import verify

    grid = chebyshev6.frequencies_mhz.numpy()
    f1, f2 = chebyshev6.spec.passband_mhz
    inband = grid[(grid >= f1) & (grid <= f2)]
    frequency = {"lower edge": inband[0], "upper edge": inband[-1]}.get(where) if isinstance(where, str) else \
        inband[int(round(where * (len(inband) - 1)))]
    with LoopbackBench(filter_model=chebyshev6, unit_seed=0, start=np.zeros(6), persona=dialect, lifetime_s=30) as loop:
        loop.vna.unit = OnePointShort(chebyshev6, float(frequency), excess_db)
        bench = loop.bench(vna={**FAST_VNA, "bits": bits, "dialect": dialect}, robot=FAST_ROBOT, fsync=False)
        bench.vna.use_grid(float(grid[0]), float(grid[-1]), len(grid))
        spec = bench.resolve_spec(chebyshev6.spec)
        bench.connect()
        try:
            verdict = verify(bench, bench.filter_model(spec=spec, dtype=torch.float64), spec, margin_db=0.0)
            loop.vna.unit.excess_db = -excess_db  # the same point inside the spec: now it passes
            passing = verify(bench, bench.filter_model(spec=spec, dtype=torch.float64), spec, margin_db=0.0)
        finally:
            bench.close()
    assert not verdict["passed"] and verdict["worst_frequency_mhz"] == pytest.approx(frequency, abs=1e-9)
    assert passing["passed"]


# -- the fixture ----------------------------------------------------------------------------------


def test_bench_fixture_measures_the_phase_loading_and_delay_with_an_open(detuned_loop, tmp_path):
    from tunekit.cli import cli

    detuned_loop.unit.fixture = (12.0, 0.035)
    detuned_loop.unit.standard = "open"
    result = CliRunner().invoke(cli, ["bench", "fixture", "--bench", str(bench_file_of(detuned_loop, tmp_path / "b.toml")),
                                      "--standard", "open"])
    assert result.exit_code == 0, result.output
    assert "port_phase_deg = 12.000" in result.output and "cable_delay_ns = 0.035000" in result.output
    detuned_loop.unit.standard = None
    result = CliRunner().invoke(cli, ["bench", "fixture", "--bench", str(tmp_path / "b.toml")])
    assert result.exit_code == 2 and "connect the open at the filter's port 1" in result.output


@pytest.fixture
def phase_run(make_run):
    return make_run("phase", {
        "filter": {"kind": "coupling-matrix", "preset": "easy-2", "dtype": "float64"},
        "observation": {"kind": "s11-db", "complex_s11": True},
        "agent": {"kind": "coordinate-search", "objective": "worst"}, "env": {"max_steps": 3},
    })


def test_a_phase_reading_policy_is_told_the_fixture_it_trained_with_and_the_benchs(phase_run, detuned_loop, tmp_path):
    from tunekit.procedures.apply import apply

    unknown = apply(phase_run, bench_file_of(detuned_loop, tmp_path / "u.toml"), out=tmp_path / "unknown")
    assert unknown.report["fixture"]["verdict"] == "unknown"
    assert "the bench's fixture is unknown" in unknown.report["notes"][0]
    assert "Note: this policy reads the phase of S11" in (tmp_path / "unknown" / "report.md").read_text()

    same = apply(phase_run, bench_file_of(detuned_loop, tmp_path / "s.toml", fixture={"cable_delay_ns": 0.001}),
                 out=tmp_path / "same")
    assert same.report["fixture"]["verdict"] == "matches" and same.report["fixture"]["s11_phase_difference_deg"] < 1.1

    near = apply(phase_run, bench_file_of(detuned_loop, tmp_path / "n.toml", fixture={"cable_delay_ns": 0.025}),
                 out=tmp_path / "near")  # 25 ps: about 13 degrees of S11 phase at 740 MHz
    assert near.report["fixture"]["verdict"] == "warned" and "beyond the 10 degrees" in near.report["notes"][0]

    off = bench_file_of(detuned_loop, tmp_path / "o.toml", fixture={"cable_delay_ns": 0.060})  # about 32 degrees
    with pytest.raises(BenchConfigError, match=r"0 ps at port 1, the bench measures 0 deg / 60 ps .*more than 20 degrees"):
        apply(phase_run, off, out=tmp_path / "refused")
    refused = json.loads((tmp_path / "refused" / "report.json").read_text())
    assert refused["status"] == "refused" and refused["steps"] == 0 and "resume" not in refused
    accepted = apply(phase_run, off, out=tmp_path / "accepted", accept_fixture=True)
    assert accepted.report["fixture"]["verdict"] == "warned" and "--accept-fixture" in accepted.report["notes"][0]


def test_a_policy_reading_only_the_magnitude_does_not_see_the_fixture(search_run, detuned_loop, tmp_path):
    from tunekit.procedures.apply import apply

    result = apply(search_run, bench_file_of(detuned_loop, tmp_path / "b.toml", fixture={"cable_delay_ns": 2.5}),
                   out=tmp_path / "out", max_steps=2)
    assert result.report["fixture"]["verdict"] == "not read" and not result.report["notes"]
