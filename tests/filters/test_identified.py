"""An identified screw model and its domain randomisation as ``coupling-matrix`` options.

Given the parametric model's own D_k and Q_k as ``screw_derivatives`` / ``screw_curvatures``, the
filter is the preset bit for bit; shapes, symmetry and monotonicity are refused naming the screw;
each spread is off at 0 (the same units as before) and, when on, draws the declared spread.
"""

import math

import numpy as np
import pytest
import torch

from tunekit.filters.coupling_matrix import CouplingMatrixFilter, FilterParameterError


@pytest.fixture(scope="module")
def paper4():
    return CouplingMatrixFilter(preset="paper-4", dtype="float64")


def test_the_parametric_screw_model_given_explicitly_is_the_preset_bit_for_bit(paper4):
    twin = CouplingMatrixFilter(preset="paper-4", dtype="float64",
                                screw_derivatives=paper4.screw_model.derivative.tolist(),
                                screw_curvatures=paper4.screw_model.curvature.tolist())
    seeds, screws = [3, 4, 5], paper4.sample_screws(3, torch.Generator().manual_seed(0))
    assert torch.equal(paper4.measure(screws, paper4.units(seeds)).s11, twin.measure(screws, twin.units(seeds)).s11)


def test_without_curvatures_the_depth_law_is_nonlinearity_times_the_derivatives(paper4):
    twin = CouplingMatrixFilter(preset="paper-4", dtype="float64", screw_derivatives=paper4.screw_model.derivative.tolist())
    np.testing.assert_array_equal(twin.screw_model.curvature, 0.05 * paper4.screw_model.derivative)


def test_a_cross_talk_entry_moves_the_coupling_it_names(paper4):
    derivatives = paper4.screw_model.derivative.copy()
    derivatives[0, 2, 3] = derivatives[0, 3, 2] = 0.01  # R1 also moves M23, two irises away
    twin = CouplingMatrixFilter(preset="paper-4", dtype="float64", screw_derivatives=derivatives.tolist(),
                                screw_curvatures=np.zeros_like(derivatives).tolist())
    units = twin.units([0])
    z = twin.tuned_screws(units)
    moved = z.clone()
    moved[0, 0] += 0.5
    change = twin.matrix(moved, units) - twin.matrix(z, units)
    assert float(change[0, 2, 3]) == pytest.approx(0.5 * 0.01 * float(units["sensitivity"][0, 0]), rel=1e-12)


@pytest.mark.parametrize("change, message", [
    (lambda d: d[:3], r"3 matrices, but the design has 4 screws \(R1, R2, R3, R4\)"),
    (lambda d: [row[:5] for row in d], r"screw_derivatives\[0\] \(screw R1\): 5 rows"),
    (lambda d: [*d[:2], (np.asarray(d[2]) + np.triu(np.ones((6, 6)), 1) * 0.1).tolist(), d[3]],
     r"screw_derivatives\[2\] \(screw R3\): not symmetric"),
])
def test_a_malformed_screw_model_is_refused_naming_the_screw(paper4, change, message):
    with pytest.raises(FilterParameterError, match=message):
        CouplingMatrixFilter(preset="paper-4", screw_derivatives=change(paper4.screw_model.derivative.tolist()))


def test_a_curvature_that_turns_a_screw_back_is_refused_with_the_valid_range(paper4):
    curvatures = paper4.screw_model.curvature.copy()
    curvatures[1] = -0.5 * paper4.screw_model.derivative[1]  # R2's rate 0.35 - 0.175 z reaches 0 at z = 2
    with pytest.raises(FilterParameterError, match=r"screw_curvatures\[1\] \(screw R2\).*valid: \|curvature\| < 0\.1167"):
        CouplingMatrixFilter(preset="paper-4", screw_derivatives=paper4.screw_model.derivative.tolist(),
                             screw_curvatures=curvatures.tolist())


def test_spreads_off_draw_the_same_units_as_before(paper4):
    zero = CouplingMatrixFilter(preset="paper-4", dtype="float64", crosstalk_spread=0.0, q_spread=0.0,
                                delay_spread_ns=0.0, curvature_spread=0.0)
    a, b = paper4.units([1, 2]), zero.units([1, 2])
    assert sorted(a.keys()) == sorted(b.keys())
    for key in a.keys():
        assert torch.equal(a[key], b[key])


def test_each_spread_draws_its_declared_log_normal_spread_over_units():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64", crosstalk_spread=0.2, curvature_spread=0.3,
                                 q_spread=0.1, delay_spread_ns=0.02)
    units = model.units(torch.arange(2000))
    assert float(units["crosstalk_scale"].log().std()) == pytest.approx(0.2, rel=0.05)
    assert float(units["curvature_scale"].log().std()) == pytest.approx(0.3, rel=0.05)
    assert float(units["q_scale"].log().std()) == pytest.approx(0.1, rel=0.05)
    assert float(units["delay_ns"].std()) == pytest.approx(0.02, rel=0.05)
    # at the tuned positions the cross-talk and curvature scales change nothing: z* is still where a unit is tuned
    plain = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    seeds = torch.arange(8)
    np.testing.assert_allclose(model.matrix(model.tuned_screws(model.units(seeds)), model.units(seeds)),
                               plain.matrix(plain.tuned_screws(plain.units(seeds)), plain.units(seeds)), atol=1e-14)


def test_a_units_residual_delay_turns_the_phase_and_leaves_the_magnitude():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64", delay_spread_ns=0.05)
    plain = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    units = model.units([7])
    z = model.tuned_screws(units)
    delayed, clean = model.measure(z, units), plain.measure(z, plain.units([7]))
    tau = units["delay_ns"][0]
    w = 2 * math.pi * model.frequencies_mhz * 1e-3
    np.testing.assert_allclose(delayed.s11, clean.s11 * torch.exp(-2j * tau[0] * w), atol=1e-12)
    np.testing.assert_allclose(delayed.s21, clean.s21 * torch.exp(-1j * (tau[0] + tau[1]) * w), atol=1e-12)
    np.testing.assert_allclose(delayed.s21.abs(), clean.s21.abs(), atol=1e-12)


def test_a_units_qu_spread_lowers_or_raises_its_loss_per_resonator():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64", q_spread=0.3)
    units = model.units([0, 1, 2, 3])
    s = model.measure(model.tuned_screws(units), units)
    power = s.s11.abs() ** 2 + s.s21.abs() ** 2
    assert bool((power < 1).all())  # passive, lossy
    lossy = [float((1 - power[i]).mean()) for i in range(4)]
    assert len({round(v, 8) for v in lossy}) == 4  # each unit its own Qu


def test_dispersion_slope_scales_every_coupling_linearly_across_the_band():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64", dispersion_slope=0.1)
    x = (model.frequencies_mhz - model.plan.centre_mhz) / model.plan.bandwidth_mhz
    np.testing.assert_allclose(model.coupling_scale, 1 + 0.1 * x, atol=1e-14)
    with pytest.raises(FilterParameterError, match="either dispersion_cutoff_mhz"):
        CouplingMatrixFilter(preset="paper-4", dispersion_slope=0.1, dispersion_cutoff_mhz=500.0)
