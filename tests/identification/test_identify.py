"""Identification on the loopback bench: a unit whose physics differ from the recipe's is poked, and the twin
written explains it; a plan beyond the soft limits, a dead screw, a bench that does not move the unit, a
robot fault and a fit that does not explain the pokes are each refused with the screw or residual named.

The loopback serves a ``coupling-matrix`` unit with other screw physics than the recipe's (stronger depth
law, leakage, loading) behind a fixture, so the truth is known: ``screw_rates`` of the served unit.
"""

import json

import numpy as np
import pytest
import tomllib
import torch
from click.testing import CliRunner

from tunekit.filters.coupling_matrix import CouplingMatrixFilter
from tunekit.hardware.errors import HardwareError
from tunekit.hardware.journal import read_journal
from tunekit.hardware.loopback import LoopbackBench
from tunekit.procedures.identification import (
    DeadScrewError,
    IdentifySettings,
    PokePlanError,
    UnexplainedPokesError,
    identify_bench,
    screw_rates,
)

from ..hardware.conftest import FAST_ROBOT, FAST_VNA

# the recipe's physics and the served unit's: the depth law three times as strong, the leakage 2.5 times
RECIPE = {"preset": "paper-4"}
SERVED = {"preset": "paper-4", "nonlinearity": 0.15, "leakage": 0.05, "sensitivity": 0.5}
FIXTURE = (10.0, 0.05)  # port phase loading deg, one-way delay ns
UNIT = 1000


@pytest.fixture(scope="module")
def recipe_model():
    return CouplingMatrixFilter(**RECIPE, dtype="float64")


@pytest.fixture(scope="module")
def served():
    return CouplingMatrixFilter(**SERVED, dtype="float64")


def start_near_tune(model, unit=UNIT, sigma=0.6, seed=1):
    tuned = model.tuned_screws(model.units([unit]))[0].numpy()
    return np.clip(tuned + sigma * np.random.default_rng(seed).standard_normal(tuned.shape), -2.4, 2.4)


def connect(loop, tmp_path):
    bench = loop.bench(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False, journal=str(tmp_path / "journal"))
    bench.resolve_spec()
    bench.connect()
    return bench


@pytest.fixture(scope="module")
def identified(served, recipe_model, tmp_path_factory):
    """One identification of the mismatched unit, shared by the specs that read it."""
    tmp = tmp_path_factory.mktemp("identified")
    start = start_near_tune(served)
    with LoopbackBench(filter_model=served, unit_seed=UNIT, start=start, lifetime_s=120) as loop:
        loop.unit.fixture = FIXTURE
        bench = connect(loop, tmp)
        try:
            result = identify_bench(bench, recipe_model, {"kind": "coupling-matrix", **RECIPE}, IdentifySettings())
            truth = screw_rates(served, loop.unit.units, start)
            final = loop.screws()
        finally:
            bench.close()
    return result, truth, start, final, read_journal(tmp / "journal"), tmp / "journal"


def test_identification_recovers_the_served_units_jacobian_to_one_percent(identified):
    result, truth, *_ = identified
    m = truth.shape[0]
    error = np.linalg.norm((result.rates - truth).reshape(m, -1), axis=1) / np.linalg.norm(truth.reshape(m, -1), axis=1)
    assert error.max() < 0.01, error
    # the recipe's own model is far off this unit: what the twin corrects
    assert np.abs(np.diagonal(truth, axis1=1, axis2=2)).max() > 1.3 * 0.35


def test_a_journal_of_earlier_moves_identifies_the_same_screw_law_without_moving(identified, recipe_model):
    from tunekit.procedures.identification import identify_journal

    result, truth, *_, folder = identified
    again = identify_journal(folder, recipe_model, {"kind": "coupling-matrix", **RECIPE})
    m = truth.shape[0]
    error = np.linalg.norm((again.rates - truth).reshape(m, -1), axis=1) / np.linalg.norm(truth.reshape(m, -1), axis=1)
    assert error.max() < 0.01, error
    assert again.report["moves"] == 0 and again.report["held_out_s11_rms_error_db"] < 0.1


def test_the_twin_explains_held_out_pokes_within_a_tenth_of_a_db(identified):
    report = identified[0].report
    assert report["held_out_measurements"] == 3
    assert report["held_out_s11_rms_error_db"] < 0.1
    assert report["verdict"] == "explained"


def test_qu_and_the_fixture_are_identified(identified, served):
    report = identified[0].report
    np.testing.assert_allclose(report["q_unloaded"], 3000.0, rtol=0.01)
    np.testing.assert_allclose(report["port_phase_deg"], FIXTURE[0], atol=0.1)
    np.testing.assert_allclose(report["cable_delay_ns"], FIXTURE[1], atol=1e-3)


def test_every_move_is_journaled_and_the_robot_returns_where_it_started(identified):
    result, _, start, final, records, _ = identified
    moves = [r for r in records if r["type"] == "move"]
    measures = [r for r in records if r["type"] == "measure"]
    # each screw at +1, +2, -1, -2 steps from the centre (8 moves at max_move 0.25), 3 joint pokes, back home
    assert result.report["moves"] == len(moves) > 4 * 8
    assert len(measures) == result.report["measurements"] == 1 + 4 * 4 + 3
    np.testing.assert_allclose(final, start, atol=1e-3)
    assert not [r for r in records if r["type"] == "fault"]


def test_the_twin_is_a_filter_model_with_the_identified_screw_law(identified, recipe_model):
    from tunekit.registry import validate_params
    from tunekit.plugins import registry

    result = identified[0]
    table = dict(result.twin)
    component = registry("filter").get(table.pop("kind"))
    twin = component.build(validate_params(component.params, {**table, "dtype": "float64"}, "filter"))
    # at z = z0 its screw rates are the identified J (D + Q z0), per screw, every entry
    units = twin.units([0])
    for name in ("sensitivity", "crosstalk_scale", "curvature_scale"):  # the nominal unit of its spread
        units[name] = torch.ones_like(units[name])
    np.testing.assert_allclose(screw_rates(twin, units, result.z0), result.rates, atol=1e-6)
    assert twin.bench_effects.port_phase_deg == pytest.approx((FIXTURE[0],) * 2, abs=0.1)
    assert "crosstalk_spread" in table and "q_spread" in table  # the declared randomisation


def test_tunekit_identify_writes_a_twin_recipe_that_builds(served, tmp_path):
    from tunekit.cli import cli
    from tunekit.recipe import load_recipe

    recipe = tmp_path / "recipe.toml"
    recipe.write_text('[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\n')
    with LoopbackBench(filter_model=served, unit_seed=UNIT, start=start_near_tune(served), lifetime_s=120) as loop:
        bench_file = tmp_path / "bench.toml"
        bench_file.write_text(loop.bench_toml(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False))
        result = CliRunner().invoke(cli, ["identify", str(recipe), "--bench", str(bench_file), "--out",
                                          str(tmp_path / "twin.toml")])
    assert result.exit_code == 0, result.output
    twin = load_recipe(tmp_path / "twin.toml")
    assert len(twin.component("filter").params.screw_derivatives) == 4
    twin.build("filter")
    report = json.loads((tmp_path / "twin.json").read_text())
    assert report["twin_written"] and report["held_out_s11_rms_error_db"] < 0.1
    assert (tmp_path / "twin.journal" / "journal.jsonl").exists()


def test_a_plan_beyond_the_soft_limits_is_refused_naming_the_screw_before_any_move(served, recipe_model, tmp_path):
    start = np.array([0.0, 2.8, 0.0, 0.0])  # R2 0.2 below its +3 limit: +2 steps would reach 3.3
    with LoopbackBench(filter_model=served, unit_seed=UNIT, start=start, lifetime_s=60) as loop:
        bench = connect(loop, tmp_path)
        try:
            with pytest.raises(PokePlanError, match=r"R2 at \+2\.800 would go to \+3\.300") as caught:
                identify_bench(bench, recipe_model, {"kind": "coupling-matrix", **RECIPE})
            np.testing.assert_allclose(loop.screws(), start, atol=1e-6)
        finally:
            bench.close()
    assert "R1" not in str(caught.value)
    assert not [r for r in read_journal(tmp_path / "journal") if r["type"] == "move"]


def test_a_screw_with_no_effect_is_named(served, recipe_model, tmp_path):
    start = start_near_tune(served)
    with LoopbackBench(filter_model=served, unit_seed=UNIT, start=start, lifetime_s=60) as loop:
        robot = loop.unit.screws
        loop.unit.screws = lambda: np.concatenate((robot()[:2], [start[2]], robot()[3:]))  # R3's screwdriver slips
        bench = connect(loop, tmp_path)
        try:
            with pytest.raises(DeadScrewError, match=r"screw\(s\) with no measurable effect: R3 ") as caught:
                identify_bench(bench, recipe_model, {"kind": "coupling-matrix", **RECIPE})
        finally:
            bench.close()
    assert "R1" not in str(caught.value) and "R4" not in str(caught.value)
    records = read_journal(tmp_path / "journal")
    assert records[-1]["type"] == "fault" and records[-1]["error"] == "DeadScrewError"


def test_a_bench_that_does_not_move_the_unit_is_reported_as_such(served, recipe_model, tmp_path):
    start = start_near_tune(served)
    with LoopbackBench(filter_model=served, unit_seed=UNIT, start=start, lifetime_s=60) as loop:
        loop.unit.screws = lambda: start.copy()  # the robot turns, the unit's screws stay
        bench = connect(loop, tmp_path)
        try:
            with pytest.raises(DeadScrewError, match="the bench does not move the unit"):
                identify_bench(bench, recipe_model, {"kind": "coupling-matrix", **RECIPE})
        finally:
            bench.close()


def test_a_robot_fault_stops_identification_with_the_journal_complete(served, recipe_model, tmp_path):
    with LoopbackBench(filter_model=served, unit_seed=UNIT, start=start_near_tune(served), lifetime_s=60) as loop:
        bench = connect(loop, tmp_path)
        loop.robot.faults.arm("refuse_move")
        try:
            with pytest.raises(HardwareError):
                identify_bench(bench, recipe_model, {"kind": "coupling-matrix", **RECIPE})
        finally:
            bench.close()
    types = [r["type"] for r in read_journal(tmp_path / "journal")]
    assert "fault" in types and types[-1] == "stop"


def test_a_fit_that_does_not_explain_the_pokes_writes_no_twin_and_names_the_residual(recipe_model, tmp_path):
    from tunekit.cli import cli

    # strong waveguide dispersion the recipe does not have, and identification not asked to fit it
    served = CouplingMatrixFilter(preset="paper-4", dtype="float64", dispersion_cutoff_mhz=650.0)
    recipe = tmp_path / "recipe.toml"
    recipe.write_text('[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\n')
    with LoopbackBench(filter_model=served, unit_seed=UNIT, start=start_near_tune(served), lifetime_s=120) as loop:
        bench_file = tmp_path / "bench.toml"
        bench_file.write_text(loop.bench_toml(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False))
        result = CliRunner().invoke(cli, ["identify", str(recipe), "--bench", str(bench_file), "--out",
                                          str(tmp_path / "twin.toml")])
    assert result.exit_code == 1, result.output
    assert "not explained by a coupling matrix" in result.output and "noise units" in result.output
    assert not (tmp_path / "twin.toml").exists()
    records = read_journal(tmp_path / "twin.journal")
    assert records[-1]["type"] == "fault" and records[-1]["error"] == "UnexplainedPokesError"
