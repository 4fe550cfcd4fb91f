"""The lc-ladder filter: tunekit's contract, and the physics against closed forms."""

import math

import pytest
import torch

import tunekit_lc_ladder
from tunekit.testing import check_filter_model, check_plugin
from tunekit_lc_ladder import LCLadderFilter, chebyshev_g_values


@pytest.mark.parametrize("params", [{}, {"order": 2, "dtype": "float64"}, {"order": 5, "q_inductor": float("inf")}])
def test_passes_the_filter_model_contract(params):
    check_filter_model(LCLadderFilter, params)


def test_the_plugin_registers_lc_ladder():
    assert check_plugin(tunekit_lc_ladder, name="tunekit-lc-ladder") == {"filter": ["lc-ladder"]}


def test_g_values_match_the_chain_matrix_check_values():
    # check values of docs/physics.md "Synthesis", N = 4, RL = 22 dB: M_S1 = 1/sqrt(g0 g1), M12 = 1/sqrt(g1 g2), M23 = 1/sqrt(g2 g3)
    g = chebyshev_g_values(4, 22.0)
    assert 1 / math.sqrt(g[0] * g[1]) == pytest.approx(1.0822, abs=1e-4)
    assert 1 / math.sqrt(g[1] * g[2]) == pytest.approx(0.9600, abs=1e-4)
    assert 1 / math.sqrt(g[2] * g[3]) == pytest.approx(0.7268, abs=1e-4)


def ideal_units(model, n=1):
    units = model.units(torch.arange(n))
    units["cap_error"].zero_()
    units["inductor_error"].zero_()
    return units


@pytest.mark.parametrize("order", [2, 3, 4, 5])
def test_an_ideal_lossless_board_is_the_chebyshev_design(order):
    model = LCLadderFilter(order=order, design_return_loss_db=22.0, return_loss_db=20.0, q_inductor=float("inf"),
                           dtype="float64", num_points=801)
    sweep = model.measure(torch.zeros(1, order, dtype=torch.float64), ideal_units(model))
    # equiripple: the worst in-band return loss is the design's, and no power is lost
    assert model.spec.worst_return_loss_db(sweep).item() == pytest.approx(22.0, abs=0.02)
    power = sweep.s11.abs() ** 2 + sweep.s21.abs() ** 2
    assert torch.allclose(power, torch.ones_like(power), atol=1e-12)
    assert torch.allclose(sweep.s22.abs(), sweep.s11.abs(), atol=1e-12)  # a lossless two-port


def test_a_trimmer_moves_its_resonance_down_when_it_adds_capacitance():
    model = LCLadderFilter(order=1, q_inductor=float("inf"), dtype="float64", num_points=2001,
                           design_return_loss_db=20.0, return_loss_db=10.0)
    units = ideal_units(model)
    f = model.frequencies_mhz
    centre = f[model.measure(torch.zeros(1, 1, dtype=torch.float64), units).s11.abs()[0].argmin()].item()
    z = 1.0
    shifted = f[model.measure(torch.full((1, 1), z, dtype=torch.float64), units).s11.abs()[0].argmin()].item()
    expected = centre / math.sqrt(1 + units["sensitivity"][0, 0].item() * z)  # f ~ 1 / sqrt(L C)
    assert centre == pytest.approx(100.0, abs=0.02) and shifted == pytest.approx(expected, abs=0.03)


def test_every_manufactured_board_can_be_tuned_and_random_ones_are_not():
    model = LCLadderFilter()
    units = model.units(torch.arange(200))
    tuned = model.tuned_screws(units)
    assert bool(model.spec.passes(model.measure(tuned, units)).all())
    assert tuned.abs().max() < 3.0
    generator = torch.Generator().manual_seed(0)
    random = model.screw_low + 6 * torch.rand(200, 3, generator=generator)
    assert model.spec.passes(model.measure(random, units)).float().mean() < 0.05


def test_inconsistent_parameters_are_named():
    from tunekit.errors import TunekitError

    with pytest.raises(TunekitError, match="return_loss_db 30.0 exceeds design_return_loss_db 26.0"):
        LCLadderFilter(return_loss_db=30.0)
    with pytest.raises(TunekitError, match="beyond screw_limit"):
        LCLadderFilter(cap_tolerance=0.2, trimmer_sensitivity=0.02)
