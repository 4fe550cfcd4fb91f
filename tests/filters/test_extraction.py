"""Coupling-matrix extraction: it recovers what made a sweep, and says so when nothing explains it."""

import math

import numpy as np
import pytest
import torch

from tunekit.filters import CouplingMatrixFilter
from tunekit.filters.extraction import ExtractionError, NoiseModel, Topology, cramer_rao_bound, extract, measured_response
from tunekit.filters.response import response


def _noisy(s: torch.Tensor, generator: torch.Generator, db: float = 0.05, deg: float = 0.5) -> torch.Tensor:
    magnitude = db * math.log(10.0) / 20.0 * torch.randn(s.shape, generator=generator, dtype=torch.float64)
    phase = math.radians(deg) * torch.randn(s.shape, generator=generator, dtype=torch.float64)
    return s * torch.exp(magnitude + 1j * phase)


def _random_units(model, n, seed=1):
    units = model.units(torch.arange(n) + 100)
    screws = model.sample_screws(n, torch.Generator().manual_seed(seed))
    return model.matrix(screws, units), model.measure(screws, units)


def _fixture(model, a1, b1, a2, b2):
    """``(e11, e21, e22)`` ``(P,)`` the phase loading of a fixture (``docs/diagnosis.md``'s model)."""
    x = (model.frequencies_mhz.double() - model.plan.centre_mhz) / model.plan.bandwidth_mhz
    return (torch.exp(-1j * (a1 + b1 * x)), torch.exp(-0.5j * ((a1 + a2) + (b1 + b2) * x)), torch.exp(-1j * (a2 + b2 * x)))


def _fit(model, sweep, **kw):
    return extract(sweep.frequencies_mhz, sweep.s11, sweep.s21, sweep.s22, passband_mhz=(model.plan.f1_mhz, model.plan.f2_mhz),
                   design=model.design, q_unloaded=model.values["q_unloaded"], **kw)


@pytest.mark.parametrize("preset", ["paper-4", "folded-4-2"])
def test_it_recovers_the_matrix_of_detuned_units_from_noisy_sweeps(preset):
    model = CouplingMatrixFilter(preset=preset, dtype="float64")
    truth, sweep = _random_units(model, 6)
    g = torch.Generator().manual_seed(0)
    noisy = type(sweep)(sweep.frequencies_mhz, *(_noisy(s, g) for s in (sweep.s11, sweep.s21, sweep.s22)))
    fit = _fit(model, noisy)
    topology = Topology.of_design(model.design)
    rms = (topology.values(fit.matrix) - topology.values(truth)).pow(2).mean(dim=1).sqrt()
    assert float(rms.max()) < 1.5e-3
    # the residual reads in noise units: about 1 when the model explains the sweep
    assert bool(fit.reliable.all()) and 0.5 < float(fit.residual.mean()) < 1.5
    assert torch.allclose(fit.q_unloaded.mean(dim=1), torch.full((6,), model.values["q_unloaded"], dtype=torch.float64), rtol=0.05)


def test_transmission_zeros_come_back_from_the_cross_coupling():
    model = CouplingMatrixFilter(preset="folded-6-2", dtype="float64")
    truth, sweep = _random_units(model, 3)
    fit = _fit(model, sweep)
    assert torch.allclose(fit.matrix, truth, atol=1e-4)
    cross = [(i, j) for i, j in Topology.of_design(model.design).entries if j - i > 1 and i > 0 and j < model.order + 1]
    assert cross, "folded-6-2 has a cross coupling"


def test_port_phase_loading_and_per_resonator_q_are_de_embedded():
    model = CouplingMatrixFilter(preset="chebyshev-6", dtype="float64")
    truth, _ = _random_units(model, 2)
    q = torch.tensor([[2000.0, 2500, 3000, 3500, 4000, 4500], [3000.0] * 6], dtype=torch.float64)
    s = response(truth, model.lam.double(), 1.0 / (model.plan.fractional_bandwidth * q), method="direct")
    x = (model.frequencies_mhz.double() - model.plan.centre_mhz) / model.plan.bandwidth_mhz
    a1, b1, a2, b2 = 0.4, 1.5, -0.3, 0.8
    e11, e22 = torch.exp(-1j * (a1 + b1 * x)), torch.exp(-1j * (a2 + b2 * x))
    e21 = torch.exp(-0.5j * ((a1 + a2) + (b1 + b2) * x))
    fit = extract(model.frequencies_mhz, s.s11 * e11, s.s21 * e21, s.s22 * e22, passband_mhz=(model.plan.f1_mhz, model.plan.f2_mhz),
                  design=model.design, q_unloaded=4000.0, per_resonator_q=True)
    assert torch.allclose(fit.matrix, truth, atol=1e-4)
    assert torch.allclose(fit.q_unloaded, q, rtol=0.02)
    assert torch.allclose(fit.phase, torch.tensor([a1, b1, a2, b2], dtype=torch.float64).expand(2, 4), atol=1e-3)
    # the fitted model, phase loading on, reproduces the measured curves
    s11, s21, _ = measured_response(fit, model.frequencies_mhz, (model.plan.f1_mhz, model.plan.f2_mhz))
    assert torch.allclose(s11, s.s11 * e11, atol=1e-4) and torch.allclose(s21, s.s21 * e21, atol=1e-4)


def test_the_residual_is_weighed_by_the_magnitude_noise_along_s_and_the_phase_noise_across_it():
    noise = NoiseModel(magnitude_db=0.05, phase_deg=0.5, floor_db=-200.0)
    data = torch.tensor([[[0.5 * complex(math.cos(1.0), math.sin(1.0))]]], dtype=torch.complex128)
    weight = noise.weight(data)
    magnitude, phase = 0.05 * math.log(10.0) / 20.0, math.radians(0.5)
    # a magnitude error of one noise standard deviation, then a phase error of one, each read as 1
    along = data * (math.exp(magnitude) - 1.0)
    across = data * (complex(math.cos(phase), math.sin(phase)) - 1.0)
    assert abs(abs(weight(along)[0, 0, 0]) - 1.0) < 1e-2 and abs(weight(along)[0, 0, 0].imag) < 1e-12
    assert abs(abs(weight(across)[0, 0, 0]) - 1.0) < 1e-2 and abs(weight(across)[0, 0, 0].real) < 1e-2


def test_sweeps_through_one_fixture_share_its_phase_loading_and_pin_the_end_resonators():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    truth, sweep = _random_units(model, 16, seed=3)
    g = torch.Generator().manual_seed(0)
    x = (model.frequencies_mhz.double() - model.plan.centre_mhz) / model.plan.bandwidth_mhz
    a1, b1, a2, b2 = 0.6, 1.5, -0.4, 1.0
    e11, e22 = torch.exp(-1j * (a1 + b1 * x)), torch.exp(-1j * (a2 + b2 * x))
    e21 = torch.exp(-0.5j * ((a1 + a2) + (b1 + b2) * x))
    curves = [_noisy(s, g) * e for s, e in ((sweep.s11, e11), (sweep.s21, e21), (sweep.s22, e22))]
    noisy = type(sweep)(sweep.frequencies_mhz, *curves)
    topology = Topology.of_design(model.design)
    alone, shared = (_fit(model, noisy, shared_phase=flag) for flag in (False, True))
    rms = lambda fit: float((topology.values(fit.matrix) - topology.values(truth)).pow(2).mean().sqrt())  # noqa: E731
    assert torch.allclose(shared.extra["shared_phase"], torch.tensor([a1, b1, a2, b2], dtype=torch.float64), atol=2e-3)
    assert bool(shared.reliable.all()) and torch.allclose(shared.phase, shared.extra["shared_phase"].expand(16, 4))
    # each sweep alone cannot tell its port delays from its end resonators' tuning as well as 16 together
    assert rms(shared) < 0.7 * rms(alone) and rms(shared) < 1e-3


def test_a_sweep_that_covers_part_of_the_passband_still_fits():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    truth, sweep = _random_units(model, 3)
    keep = sweep.frequencies_mhz < model.plan.f1_mhz + 0.6 * model.plan.bandwidth_mhz  # lower 60 % of the band and below
    fit = extract(sweep.frequencies_mhz[keep], sweep.s11[:, keep], sweep.s21[:, keep], sweep.s22[:, keep],
                  passband_mhz=(model.plan.f1_mhz, model.plan.f2_mhz), design=model.design, q_unloaded=3000.0)
    assert torch.allclose(fit.matrix, truth, atol=1e-3) and bool(fit.reliable.all())


def test_a_topology_that_cannot_explain_the_sweep_is_no_reliable_fit():
    folded = CouplingMatrixFilter(preset="folded-4-2", dtype="float64")
    units = folded.units([0])
    sweep = folded.measure(folded.tuned_screws(units), units)
    chain = np.array(folded.design)
    chain[1, 4] = chain[4, 1] = 0.0  # a chain cannot make the folded quartet's transmission zeros
    fit = extract(sweep.frequencies_mhz, sweep.s11, sweep.s21, sweep.s22, passband_mhz=(folded.plan.f1_mhz, folded.plan.f2_mhz),
                  design=chain, q_unloaded=4000.0, noise=NoiseModel(0.05, 0.5))
    assert not bool(fit.reliable[0]) and float(fit.residual[0]) > 10.0
    assert float(fit.worst_error_db[0]) > 3.0


def test_a_reflection_only_fit_of_an_inline_filter_recovers_its_matrix():
    # S11 alone fixes a lossless inline filter (no transmission zeros to place on one side or the
    # other); port 2's phase loading is not seen, so it is not fitted
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    units = model.units([3])
    screws = model.tuned_screws(units) + torch.tensor([[0.3, -0.2, 0.25, -0.1]], dtype=torch.float64)
    truth, sweep = model.matrix(screws, units), model.measure(screws, units)
    fit = extract(sweep.frequencies_mhz, sweep.s11, None, None, passband_mhz=(731.0, 747.0), design=model.design,
                  noise=NoiseModel(0.01, 0.1))
    assert bool(fit.reliable[0])
    topology = Topology.of_design(model.design)
    error = (topology.values(fit.matrix[0]).abs() - topology.values(truth[0]).abs()).abs().max()
    assert float(error) < 2e-3
    assert float(fit.phase[0, 2:].abs().max()) == 0.0


def test_dispersive_couplings_and_a_waveguide_mapping_are_fitted_back():
    # a sweep made with couplings that grow across the band (M_ij (1 + d x)) and lam in the guide
    # wavelength: the dispersive fit finds the slopes and explains the sweep; the plain one cannot
    from tunekit.filters.extraction import _Model, frequency_mapping

    model = CouplingMatrixFilter(preset="chebyshev-6", dtype="float64", coupling_screws=False)
    units = model.units([5])
    truth = model.matrix(model.tuned_screws(units) + 0.1, units)
    topology = Topology.of_design(model.design)
    f = model.frequencies_mhz
    passband = (model.plan.f1_mhz, model.plan.f2_mhz)
    lam, x = frequency_mapping(f, passband, cutoff_mhz=1300.0)
    forward = _Model(topology, lam, x, False, 3, dispersion=True)
    slopes = torch.tensor([[0.04, -0.03]], dtype=torch.float64)
    g = 1.0 / ((passband[1] - passband[0]) / math.sqrt(passband[0] * passband[1]) * 3000.0)
    p = torch.cat((topology.values(truth), torch.tensor([[g]], dtype=torch.float64), slopes, torch.zeros(1, 4, dtype=torch.float64)), 1)
    curves, _ = forward(p, False)
    s11, s21, s22 = curves[:, 0], curves[:, 1], curves[:, 2]
    kwargs = dict(passband_mhz=passband, design=model.design, q_unloaded=3000.0, noise=NoiseModel(0.01, 0.1))
    plain = extract(f, s11, s21, s22, **kwargs)
    fitted = extract(f, s11, s21, s22, dispersion=True, cutoff_mhz=1300.0, **kwargs)
    assert bool(fitted.reliable[0]) and not bool(plain.reliable[0])
    np.testing.assert_allclose(fitted.dispersion[0].numpy(), slopes[0].numpy(), atol=2e-3)
    assert fitted.residual[0] < 0.2 * plain.residual[0]
    m11, m21, _ = measured_response(fitted, f, passband)
    assert float((m11 - s11).abs().max()) < 5e-3 and float((m21 - s21).abs().max()) < 5e-3


def test_a_fit_window_fits_and_judges_only_its_points():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    units = model.units([2])
    sweep = model.measure(model.tuned_screws(units), units)
    s11 = sweep.s11.clone()
    s11[:, :20] = 0.5  # junk below the window (a spurious mode, a fixture resonance)
    kwargs = dict(passband_mhz=(731.0, 747.0), design=model.design, noise=NoiseModel(0.01, 0.1))
    assert not bool(extract(sweep.frequencies_mhz, s11, sweep.s21, sweep.s22, **kwargs).reliable[0])
    low = float(sweep.frequencies_mhz[20])
    windowed = extract(sweep.frequencies_mhz, s11, sweep.s21, sweep.s22, fit_window_mhz=(low, 760.0), **kwargs)
    assert bool(windowed.reliable[0]) and windowed.extra["fit_window_mhz"] == (low, 760.0)


def test_the_scatter_of_fits_over_noise_is_the_cramer_rao_bound():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    units = model.units([7])
    screws = model.tuned_screws(units) + torch.tensor([[0.8, -0.5, 0.3, -0.9]], dtype=torch.float64)
    truth, sweep = model.matrix(screws, units), model.measure(screws, units)
    g = torch.Generator().manual_seed(0)
    n = 48
    phase = torch.tensor([[0.3, 0.6, -0.2, 0.4]], dtype=torch.float64)  # a fixture the fit does not start from
    noisy = type(sweep)(sweep.frequencies_mhz, *(_noisy(s.expand(n, -1), g) * e for s, e in
                                                 zip((sweep.s11, sweep.s21, sweep.s22), _fixture(model, *phase[0].tolist()))))
    exact = NoiseModel(0.05, 0.5, floor_db=-300.0)  # the simulated noise has no floor
    fit = _fit(model, noisy, noise=exact)
    topology = Topology.of_design(model.design)
    scatter = (topology.values(fit.matrix) - topology.values(truth)).pow(2).mean(dim=0).sqrt()
    bound = cramer_rao_bound(sweep.frequencies_mhz, truth, passband_mhz=(model.plan.f1_mhz, model.plan.f2_mhz),
                             loss=float(model.loss), phase=phase, noise=exact)[0]
    # 48 draws estimate each rms within about 20 %; the fit is efficient, so it sits at the bound
    assert bool(((scatter / bound) > 0.7).all()) and bool(((scatter / bound) < 1.4).all())
    held = cramer_rao_bound(sweep.frequencies_mhz, truth, passband_mhz=(model.plan.f1_mhz, model.plan.f2_mhz),
                            loss=float(model.loss), held_phase=True)[0]
    assert bool((held <= bound * (1 + 1e-9)).all())


def test_the_bound_says_what_trades_off_with_the_couplings():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    truth, sweep = _random_units(model, 4)
    kw = dict(passband_mhz=(model.plan.f1_mhz, model.plan.f2_mhz), loss=float(model.loss))
    alone = cramer_rao_bound(sweep.frequencies_mhz, truth, **kw)
    delays = cramer_rao_bound(sweep.frequencies_mhz, truth, known=("delays",), **kw)
    loading = cramer_rao_bound(sweep.frequencies_mhz, truth, held_phase=True, **kw)
    # knowing more never loosens the bound, and knowing the port delays tightens it
    assert bool((loading <= delays * (1 + 1e-9)).all()) and bool((delays <= alone * (1 + 1e-9)).all())
    assert float(delays.pow(2).mean()) < float(alone.pow(2).mean())
    with pytest.raises(ExtractionError, match="known = \\('cables',\\)"):
        cramer_rao_bound(sweep.frequencies_mhz, truth, known=("cables",), **kw)


def test_a_fit_comes_back_with_the_designs_signs_and_the_same_response():
    """A sweep does not fix a row's sign: D M D fits it as well; the extraction hands back the design's."""
    from tunekit.filters.extraction import design_gauge

    model = CouplingMatrixFilter(preset="folded-6-2", dtype="float64")
    truth, sweep = _random_units(model, 3)
    fit = _fit(model, sweep)
    flip = torch.tensor([1.0, 1.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0], dtype=torch.float64)  # the load flipped too
    flipped = flip[:, None] * fit.matrix * flip[None, :]
    phase = fit.phase.clone()
    phase[:, 2] -= 2.0 * math.pi  # the same S21: a2 carries the load's sign
    assert not torch.equal(torch.sign(flipped), torch.sign(fit.matrix))
    matrix, gauged_phase = design_gauge(flipped, phase, torch.as_tensor(model.design))
    assert torch.allclose(matrix, fit.matrix)  # cross couplings included: their sign is physical
    plane = (model.plan.f1_mhz, model.plan.f2_mhz)
    again = type(fit)(**{**fit.__dict__, "matrix": matrix, "phase": gauged_phase})
    for before, after in zip(measured_response(fit, sweep.frequencies_mhz, plane), measured_response(again, sweep.frequencies_mhz, plane)):
        assert torch.allclose(before, after, atol=1e-10)
    assert torch.allclose(fit.matrix, truth, atol=1e-4)


def test_a_combline_sweep_at_its_tuned_screws_extracts_near_the_design_with_its_signs():
    """The second physics' couplings disperse; its extraction still lands on the design's signs and basin."""
    from tunekit.filters.combline import ComblineFilter

    combline = ComblineFilter(preset="chebyshev-6")
    matrix_model = CouplingMatrixFilter(preset="chebyshev-6", dtype="float64")
    units = combline.units(torch.arange(900_000, 900_002))
    sweep = combline.measure(units["tuned_screws"], units)
    fit = _fit(matrix_model, sweep, dispersion=True)
    design = torch.as_tensor(matrix_model.design)
    main_line = [(k, k + 1) for k in range(matrix_model.order + 1)]
    for i, j in main_line:
        assert torch.all(torch.sign(fit.matrix[:, i, j]) == torch.sign(design[i, j]))
    assert float((fit.matrix - design).abs().amax()) < 0.1


def test_a_weak_cross_couplings_sign_never_flips_a_strong_coupling():
    """The gauge follows the design's strongest couplings: a cross coupling fitted with the wrong sign
    stays a wrong cross coupling, it does not turn the main line's M_45 negative."""
    from tunekit.filters.extraction import design_gauge

    design = torch.as_tensor(CouplingMatrixFilter(preset="folded-6-2").design, dtype=torch.float64)
    fitted = design.clone()
    for i, j in ((2, 5), (3, 5)):  # the cross couplings, both fitted positive
        fitted[i, j] = fitted[j, i] = -design[i, j]
    matrix, _ = design_gauge(fitted[None], torch.zeros(1, 4, dtype=torch.float64), design)
    assert torch.equal(matrix[0], fitted)
