"""Touchstone and plot export, and the ``tunekit response`` command."""

import json

import numpy as np
import pytest
import skrf
import torch
from click.testing import CliRunner

from tunekit.errors import TunekitError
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


def touchstone_rows(path):
    """``(frequencies as written, (P, 2, 2) complex S)`` parsed from a ``# MHz S RI`` file by hand."""
    rows = [line.split() for line in path.read_text().splitlines() if line.strip() and line[0] not in "!#"]
    values = np.array([[float(x) for x in row] for row in rows])
    s = (values[:, 1::2] + 1j * values[:, 2::2]).reshape(-1, 2, 2).transpose(0, 2, 1)  # column-major per row
    return values[:, 0], s


def test_touchstone_carries_exact_frequencies_and_conserves_power(tmp_path):
    model = CouplingMatrixFilter(preset="paper-4", q_unloaded=float("inf"), dtype="float64")
    units = model.units([3])
    sweep = model.measure(model.sample_screws(1, torch.Generator().manual_seed(1)), units)
    frequencies, s = touchstone_rows(write_touchstone(sweep, tmp_path / "lossless"))
    assert (frequencies == model.plan.frequencies_mhz().numpy()).all()  # the float64 grid, digit for digit
    assert frequencies[0] == 723.0 and frequencies[1] == 723.16 and frequencies[-1] == 755.0
    power = np.abs(s[:, 0, 0]) ** 2 + np.abs(s[:, 1, 0]) ** 2
    assert np.abs(power - 1).max() < 1e-12
    assert np.abs(s[:, 0, 0] - sweep.s11[0].numpy()).max() == 0.0


def test_files_are_written_from_float64_sweeps_only(tmp_path):
    model = CouplingMatrixFilter(preset="paper-4", dtype="float32")
    units = model.units([0])
    sweep = model.measure(model.tuned_screws(units), units)
    for write in (lambda: write_touchstone(sweep, tmp_path / "a.s2p"), lambda: plot_response(sweep, None, tmp_path / "a.png")):
        with pytest.raises(TunekitError, match="float64 sweeps only"):
            write()


def test_plot_is_written(tmp_path):
    model = CouplingMatrixFilter(preset="folded-6-2", dtype="float64")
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
    lossless = CliRunner().invoke(cli, ["response", str(recipe), "--screws", "random", "filter.q_unloaded=inf",
                                        "--out", str(tmp_path / "b.s2p")], catch_exceptions=False)
    assert lossless.exit_code == 0, lossless.output
    frequencies, s = touchstone_rows(tmp_path / "b.s2p")
    expected = CouplingMatrixFilter(preset="paper-4").plan.frequencies_mhz().numpy()
    assert (frequencies == expected).all()
    assert np.abs(np.abs(s[:, 0, 0]) ** 2 + np.abs(s[:, 1, 0]) ** 2 - 1).max() < 1e-12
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
