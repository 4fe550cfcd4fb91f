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
