"""A twin from several units: each unit's journal is identified on its own, the twin's law is their mean and
its spreads are the scatter the units show, in the twin's own terms; one unit is not a population.

The loopback serves three units of a mismatched paper-4 (the physics of ``test_identify``); their
manufacturing draws are known, so the spread of their screw rates is the truth the twin must find.
"""

import json

import numpy as np
import pytest
import tomllib
import torch
from click.testing import CliRunner

from tunekit.hardware.loopback import LoopbackBench
from tunekit.procedures.identification import (
    IdentificationError,
    IdentifySettings,
    identify_bench,
    population_twin,
)

from .test_identify import FIXTURE, RECIPE, connect, recipe_model, served, start_near_tune  # noqa: F401 (fixtures)

UNITS = (2000, 2001, 2002)


@pytest.fixture(scope="module")
def population(served, recipe_model, tmp_path_factory):
    """Three units identified on the loopback bench: (journals, identifications, the served units)."""
    journals, results = [], []
    for unit in UNITS:
        tmp = tmp_path_factory.mktemp(f"unit{unit}")
        with LoopbackBench(filter_model=served, unit_seed=unit, start=start_near_tune(served, unit), lifetime_s=120) as loop:
            loop.unit.fixture = FIXTURE
            bench = connect(loop, tmp)
            try:
                results.append(identify_bench(bench, recipe_model, {"kind": "coupling-matrix", **RECIPE},
                                              IdentifySettings()))
            finally:
                bench.close()
        journals.append(tmp / "journal")
    return journals, results, served.units(torch.tensor(UNITS))


def test_the_twins_spread_of_screw_rates_is_the_units_own(population, recipe_model):
    _, results, units = population
    table, report = population_twin(recipe_model, {"kind": "coupling-matrix", **RECIPE}, results, IdentifySettings())
    log_scale = torch.log(units["sensitivity"]).numpy()  # (3, m): each unit's screw-rate draw
    truth = float(np.sqrt(((log_scale - log_scale.mean(axis=0)) ** 2).sum() / (log_scale.size - log_scale.shape[1])))
    assert table["sensitivity_spread"] == pytest.approx(truth, rel=0.05, abs=0.003)
    assert report["spread_sources"]["sensitivity_spread"].startswith("measured over 12 values of 3 units")
    assert report["units"] == 3 and report["held_out_s11_rms_error_db"] < 0.1


def test_the_twins_law_is_the_mean_of_the_units_at_their_common_scale(population, recipe_model):
    _, results, units = population
    table, _ = population_twin(recipe_model, {"kind": "coupling-matrix", **RECIPE}, results, IdentifySettings())
    derivatives = np.array(table["screw_derivatives"])
    draws = units["sensitivity"].numpy()  # (3, m)
    common = draws / np.exp(np.log(draws).mean(axis=0))  # each unit's screw against the three units' scale
    for result, scale in zip(results, common):
        # every unit's law is the twin's, scaled per screw by that unit's draw (up to identification error)
        relative = np.linalg.norm(result.derivatives / scale[:, None, None] - derivatives, axis=(1, 2)) \
            / np.linalg.norm(derivatives, axis=(1, 2))
        assert relative.max() < 0.03, relative


def test_the_served_fixture_and_qu_come_back_with_no_spread_where_the_units_share_them(population, recipe_model):
    _, results, _ = population
    table, report = population_twin(recipe_model, {"kind": "coupling-matrix", **RECIPE}, results, IdentifySettings())
    assert table["bench"]["cable_delay_ns"] == pytest.approx([FIXTURE[1], FIXTURE[1]], abs=2e-3)
    # one fixture and one Qu for every served unit: what is left is identification noise
    assert report["spreads"]["delay_spread_ns"] < 2e-3 and report["spreads"]["q_spread"] < 0.05


def test_tunekit_identify_with_several_journals_writes_the_population_twin(population, tmp_path):
    from tunekit.cli import cli
    from tunekit.recipe import load_recipe

    journals, _, _ = population
    recipe = tmp_path / "recipe.toml"
    recipe.write_text('[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\n')
    args = ["identify", str(recipe), *[a for j in journals for a in ("--journal", str(j))], "--out",
            str(tmp_path / "twin.toml")]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert "3 units; spreads: sensitivity_spread" in " ".join(result.output.split())
    report = json.loads((tmp_path / "twin.json").read_text())
    assert report["twin_written"] and report["journals"] == [str(j) for j in journals]
    table = tomllib.loads((tmp_path / "twin.toml").read_text())["filter"]
    assert table["sensitivity_spread"] == report["spreads"]["sensitivity_spread"]
    load_recipe(tmp_path / "twin.toml").build("filter")


def test_one_unit_is_not_a_population(population, recipe_model):
    _, results, _ = population
    with pytest.raises(IdentificationError, match="needs at least 2 identified units, got 1"):
        population_twin(recipe_model, {"kind": "coupling-matrix", **RECIPE}, results[:1], IdentifySettings())
