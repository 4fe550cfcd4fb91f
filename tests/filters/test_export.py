"""Touchstone and plot export, and the ``tunekit response`` command."""

import json

import numpy as np
import pytest
import skrf
from click.testing import CliRunner

from tunekit.filters import CouplingMatrixFilter
from tunekit.filters.export import plot_response, write_touchstone


def test_touchstone_round_trips_through_scikit_rf(tmp_path):
    model = CouplingMatrixFilter(preset="folded-4-2", dtype="float64")
    units = model.units([0, 1])
    sweep = model.measure(model.tuned_screws(units), units)
    path = write_touchstone(sweep, tmp_path / "unit1.txt", index=1)
    assert path.suffix == ".s2p"
    network = skrf.Network(str(path))
    assert np.allclose(network.f, model.frequencies_mhz.numpy() * 1e6)
    assert np.allclose(network.s[:, 0, 0], sweep.s11[1].numpy(), atol=1e-9)
    assert np.allclose(network.s[:, 1, 0], sweep.s21[1].numpy(), atol=1e-9)
    assert np.allclose(network.s[:, 0, 1], sweep.s21[1].numpy(), atol=1e-9)
    assert np.allclose(network.s[:, 1, 1], sweep.s22[1].numpy(), atol=1e-9)


def test_plot_is_written(tmp_path):
    model = CouplingMatrixFilter(preset="folded-6-2")
    units = model.units([0])
    path = plot_response(model.measure(model.tuned_screws(units), units), model.spec, tmp_path / "r.png")
    assert path.stat().st_size > 10_000 and path.read_bytes()[:4] == b"\x89PNG"


@pytest.fixture
def recipe(write):
    return write("p.toml", 'seed = 4\n[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\n')


def test_the_response_command_writes_touchstone_and_plots(fresh_plugins, recipe, tmp_path):
    from tunekit.cli import cli

    out = CliRunner().invoke(cli, ["response", str(recipe), "--out", str(tmp_path / "a.s2p"), "--out",
                                   str(tmp_path / "a.png")], catch_exceptions=False)
    assert out.exit_code == 0, out.output
    assert "passes" in out.output and (tmp_path / "a.s2p").exists() and (tmp_path / "a.png").exists()
    random = CliRunner().invoke(cli, ["response", str(recipe), "--screws", "random", "filter.num_points=51"])
    assert random.exit_code == 0, random.output
    assert "fails" in random.output


def test_the_response_command_reads_screw_files_and_names_bad_ones(fresh_plugins, recipe, tmp_path):
    from tunekit.cli import cli

    good = tmp_path / "z.json"
    good.write_text(json.dumps({"R1": 0.1, "R2": -0.2, "R3": 0.0, "R4": 1.5}))
    out = CliRunner().invoke(cli, ["response", str(recipe), "--screws", str(good)])
    assert out.exit_code == 0, out.output
    assert "R4=+1.500" in out.output
    plain = tmp_path / "z.txt"
    plain.write_text("0.1, 0.2 0.3\n0.4")
    assert CliRunner().invoke(cli, ["response", str(recipe), "--screws", str(plain)]).exit_code == 0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"R1": 0.1, "R9": 0.0}))
    out = CliRunner().invoke(cli, ["response", str(recipe), "--screws", str(bad)])
    assert out.exit_code == 2 and "unknown: R9" in out.output and "missing: R2, R3, R4" in out.output
    out = CliRunner().invoke(cli, ["response", str(recipe), "--out", str(tmp_path / "a.csv")])
    assert out.exit_code == 2 and ".s2p" in out.output
    out = CliRunner().invoke(cli, ["response", str(recipe), "filter.q_unloaded=-1"])
    assert out.exit_code == 2 and "filter.q_unloaded" in out.output
