"""``tunekit diagnose``: a sweep and a recipe in, the matrix, its deviations and the screw moves out."""

import json

import pytest
import skrf
import torch
from click.testing import CliRunner

from tunekit.errors import TunekitError
from tunekit.filters import CouplingMatrixFilter
from tunekit.filters.diagnose import diagnose, read_touchstone, require_coupling_model, screw_jacobian
from tunekit.filters.export import write_touchstone


@pytest.fixture
def recipe(write):
    return write("p.toml", 'seed = 4\n[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\n')


def _detuned(model, seed=3):
    units = model.units([seed])
    screws = model.tuned_screws(units) + torch.tensor([[0.8, -0.5, 0.3, -1.0]], dtype=model.dtype)
    return units, screws, model.measure(screws, units)


def test_the_screw_jacobian_is_the_screw_model_seen_through_autograd():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64", sensitivity_spread=0.0)
    jacobian = screw_jacobian(model, num_units=4)
    # a screw bites at the rate D_k (1 + nonlinearity * z_k) (no sensitivity spread), taken at each
    # unit's tuned position and averaged over the units
    tuned = model.tuned_screws(model.units(torch.arange(4) + 7_000_000)).to(torch.float64)
    rate = (1.0 + model.screw_model.nonlinearity * tuned).mean(dim=0)  # (m,)
    expected = torch.as_tensor(model.screw_model.derivative) * rate[:, None, None]
    assert torch.allclose(jacobian, expected, atol=1e-12)


def test_suggested_moves_bring_a_detuned_unit_back_towards_its_tuned_screws():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    units, screws, sweep = _detuned(model)
    (result,), _ = diagnose(model, sweep)
    assert result.reliable and result.passband_coverage == 1.0
    moves = torch.tensor([list(result.suggested_moves.values())], dtype=torch.float64)
    before = (screws - model.tuned_screws(units)).abs().max()
    after = (screws + moves - model.tuned_screws(units)).abs().max()
    assert float(after) < 0.15 * float(before)
    assert list(result.deviations)[0] == "M44"  # R4 moved furthest (-1.0 units): its resonator is the most off


def test_diagnose_prints_the_matrix_json_and_a_plot(fresh_plugins, recipe, tmp_path):
    from tunekit.cli import cli

    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    _, _, sweep = _detuned(model)
    path = write_touchstone(sweep, tmp_path / "unit.s2p")
    text = CliRunner().invoke(cli, ["diagnose", str(path), str(recipe), "--out", str(tmp_path / "fit.png")])
    assert text.exit_code == 0, text.output
    assert "reliable" in text.output and "suggested moves: R1" in text.output and (tmp_path / "fit.png").stat().st_size > 10_000
    out = CliRunner().invoke(cli, ["diagnose", str(path), str(recipe), "--json"])
    assert out.exit_code == 0, out.output
    data = json.loads(out.output)
    assert {"matrix", "design_matrix", "q_unloaded", "phase_loading", "fit_error_db", "suggested_moves"} <= set(data)
    assert len(data["matrix"]) == 6 and data["fit_error_db"] < 0.01 and data["reliable"]
    assert abs(data["q_unloaded"][0] - 3000) < 30


def test_bad_sweeps_are_refused_with_the_reason(fresh_plugins, recipe, tmp_path):
    from tunekit.cli import cli

    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    units = model.units([0])
    sweep = model.measure(model.tuned_screws(units), units)
    one_port = write_touchstone(type(sweep)(sweep.frequencies_mhz, sweep.s11), tmp_path / "r.s1p")
    out = CliRunner().invoke(cli, ["diagnose", str(one_port), str(recipe)])
    assert out.exit_code == 2 and "2-port" in out.output
    elsewhere = CouplingMatrixFilter(preset="chebyshev-8", dtype="float64")
    units8 = elsewhere.units([0])
    far = write_touchstone(elsewhere.measure(elsewhere.tuned_screws(units8), units8), tmp_path / "far.s2p")
    out = CliRunner().invoke(cli, ["diagnose", str(far), str(recipe)])
    assert out.exit_code == 2 and "covers 0 % of the recipe's passband 731-747 MHz" in out.output
    missing = CliRunner().invoke(cli, ["diagnose", str(tmp_path / "none.s2p"), str(recipe)])
    assert missing.exit_code == 2 and "does not exist" in missing.output


def test_a_filter_without_a_coupling_matrix_design_is_refused_by_name():
    class Lookup:  # a filter model that only replays sweeps: no design, plan or screw model
        pass

    with pytest.raises(TunekitError, match=r"lab\.toml: filter Lookup has no coupling-matrix design \(design, plan"):
        require_coupling_model(Lookup(), "lab.toml")
    model = CouplingMatrixFilter(preset="easy-2")
    assert require_coupling_model(model, "lab.toml") is model


def test_a_sweep_the_topology_cannot_explain_is_no_reliable_fit(fresh_plugins, write, tmp_path):
    from tunekit.cli import cli

    folded = CouplingMatrixFilter(preset="folded-4-2", dtype="float64")
    units = folded.units([0])
    path = write_touchstone(folded.measure(folded.tuned_screws(units), units), tmp_path / "folded.s2p")
    chain = write("chain.toml", '[filter]\nkind = "coupling-matrix"\npreset = "none"\norder = 4\n'
                  'passband_mhz = [2110.0, 2170.0]\nspan_mhz = 240.0\nq_unloaded = 4000.0\n')
    out = CliRunner().invoke(cli, ["diagnose", str(path), str(chain), "--json"])
    assert out.exit_code == 1 and "no reliable fit" in out.output
    assert json.loads(out.output[: out.output.rindex("}") + 1])["reliable"] is False
    # the missing cross coupling, given as an extra unknown, explains it
    fixed = CliRunner().invoke(cli, ["diagnose", str(path), str(chain), "--couplings", "1-4"])
    assert fixed.exit_code == 0, fixed.output


def test_read_touchstone_gives_a_two_port_sweep(tmp_path):
    model = CouplingMatrixFilter(preset="folded-4-2", dtype="float64")
    units = model.units([0])
    sweep = model.measure(model.tuned_screws(units), units)
    read = read_touchstone(write_touchstone(sweep, tmp_path / "a.s2p"))
    assert torch.allclose(read.s21, sweep.s21.to(torch.complex128), atol=1e-9) and read.s22 is not None
    assert skrf.Network(str(tmp_path / "a.s2p")).nports == 2


def test_a_folder_is_diagnosed_file_by_file_and_each_verdict_is_its_own(fresh_plugins, recipe, tmp_path):
    from tunekit.cli import cli

    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    folder = tmp_path / "batch"
    folder.mkdir()
    for seed in (3, 5):
        write_touchstone(_detuned(model, seed)[2], folder / f"unit{seed}.s2p")
    other = CouplingMatrixFilter(preset="none", order=5, passband_mhz=[731.0, 747.0], span_mhz=32.0, num_points=201,
                                 q_unloaded=3000.0, dtype="float64")
    units = other.units([0])
    write_touchstone(other.measure(other.tuned_screws(units), units), folder / "other.s2p")  # a 5-pole filter
    out = CliRunner().invoke(cli, ["diagnose", str(folder), str(recipe), "--json", "--out", str(tmp_path / "plots"),
                                   "--restarts", "2"])
    assert out.exit_code == 1, out.output  # one sweep is not explained
    rows = json.loads(out.output[: out.output.rindex("]") + 1])
    verdicts = {row["sweep"].rsplit("/", 1)[-1]: row["reliable"] for row in rows}
    assert verdicts == {"other.s2p": False, "unit3.s2p": True, "unit5.s2p": True}
    assert {p.name for p in (tmp_path / "plots").iterdir()} == {"other.png", "unit3.png", "unit5.png"}
    alone = CliRunner().invoke(cli, ["diagnose", str(folder / "unit5.s2p"), str(recipe), "--json"])
    single = json.loads(alone.output[: alone.output.rindex("}") + 1])
    assert alone.exit_code == 0 and single["reliable"] and abs(single["s11_rms_db"] - rows[2]["s11_rms_db"]) < 1e-6
    table = CliRunner().invoke(cli, ["diagnose", str(folder / "unit3.s2p"), str(folder / "unit5.s2p"), str(recipe)])
    assert table.exit_code == 0 and "2 of 2 reliable" in table.output


def test_ports_choose_what_is_fitted_and_a_reflection_only_sweep_fits_with_ports_11(fresh_plugins, recipe, tmp_path):
    from tunekit.cli import cli

    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    _, _, sweep = _detuned(model)
    spoiled = type(sweep)(sweep.frequencies_mhz, sweep.s11, sweep.s21, 0.5 * sweep.s22)  # a bad port-2 cable
    path = write_touchstone(spoiled, tmp_path / "spoiled.s2p")
    assert CliRunner().invoke(cli, ["diagnose", str(path), str(recipe)]).exit_code == 1
    ignored = CliRunner().invoke(cli, ["diagnose", str(path), str(recipe), "--ports", "11,21"])
    assert ignored.exit_code == 0, ignored.output
    reflection = write_touchstone(type(sweep)(sweep.frequencies_mhz, sweep.s11), tmp_path / "r.s1p")
    fitted = CliRunner().invoke(cli, ["diagnose", str(reflection), str(recipe), "--ports", "11", "--json"])
    assert fitted.exit_code == 0, fitted.output
    assert json.loads(fitted.output[: fitted.output.rindex("}") + 1])["s21_rms_db"] is None


def test_a_sweep_with_a_nan_point_is_refused_naming_the_point(fresh_plugins, recipe, tmp_path):
    from tunekit.cli import cli

    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    _, _, sweep = _detuned(model)
    s11 = sweep.s11.clone()
    s11[0, 17] = float("nan")
    path = write_touchstone(type(sweep)(sweep.frequencies_mhz, s11, sweep.s21, sweep.s22), tmp_path / "nan.s2p")
    out = CliRunner().invoke(cli, ["diagnose", str(path), str(recipe)])
    assert out.exit_code == 2 and "point 17" in out.output and "NaN" in out.output


SHARED = __import__("pathlib").Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "filter12-cst"


@pytest.mark.skipif(not SHARED.is_dir(), reason="the shared filter12-cst data are not checked out beside the repo")
def test_a_real_em_sweep_is_explained_by_the_recipes_model(fresh_plugins):
    # the documented command on one of the 200 CST files: the model with the recipe's [diagnosis]
    # (cross couplings, leakage, dispersion, guide wavelength, per-cavity Qu, the fit window) explains it
    from pathlib import Path

    from tunekit.cli import cli

    recipe = Path(__file__).resolve().parents[2] / "recipes" / "diagnosis" / "filter12-cst.toml"
    out = CliRunner().invoke(cli, ["diagnose", str(SHARED / "000_Sprms.s2p"), str(recipe), "--json"])
    data = json.loads(out.output[: out.output.rindex("}") + 1])
    assert out.exit_code == 0 and data["reliable"], data["verdict"]
    assert data["s11_rms_db"] < 0.3 and data["dispersion"] is not None
