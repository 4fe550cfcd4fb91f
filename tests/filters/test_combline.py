"""The ``combline`` filter: a second physics, a circuit of shorted TEM rods and capacitive screws.

Checked against invariants of any passive reciprocal circuit (power, reciprocity), closed forms
(Cohn's midband loss of a Chebyshev filter, the delay of a matched line, the 1 / gap screw law) and
the contract every filter model keeps; the tuned screws z* are solved for, so they are checked
against the spec, not against earlier output.
"""

import math
import warnings

import numpy as np
import pytest
import torch

from tunekit.filters.combline import ComblineFilter, ComblineParameterError, UntunedUnitsWarning
from tunekit.filters.synthesis import chebyshev_g_values
from tunekit.testing import check_filter_model

NO_SPREAD = {"length_spread": 0.0, "gap_spread": 0.0, "q_spread": 0.0, "tap_spread": 0.0, "coupling_spread": 0.0,
             "parasitic_coupling": 0.0, "port_delay_spread_ps": 0.0}


@pytest.fixture(autouse=True)
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def paper4():
    return ComblineFilter(preset="paper-4", dtype="float64")


@pytest.fixture(scope="module")
def cheb6():
    return ComblineFilter(preset="chebyshev-6", dtype="float64")


def random_screws(model, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    low, high = model.screw_low, model.screw_high
    return low + (high - low) * torch.rand(n, model.num_screws, generator=g, dtype=torch.float64)


@pytest.mark.parametrize("preset", ["paper-4", "chebyshev-6"])
def test_a_lossless_circuit_conserves_power(preset):
    model = ComblineFilter(preset=preset, q_unloaded=math.inf, dtype="float64")
    units = model.units(torch.arange(5))
    sweep = model.measure(random_screws(model, 5), units)
    power = sweep.s11.abs() ** 2 + sweep.s21.abs() ** 2
    np.testing.assert_allclose(power.numpy(), 1.0, atol=1e-12)
    power2 = sweep.s22.abs() ** 2 + sweep.s21.abs() ** 2
    np.testing.assert_allclose(power2.numpy(), 1.0, atol=1e-12)


def test_a_lossy_circuit_is_passive_and_reciprocal(cheb6):
    units = cheb6.units(torch.arange(4))
    s = cheb6.s_matrix(random_screws(cheb6, 4, seed=1), units)
    np.testing.assert_allclose(s[..., 0, 1].numpy(), s[..., 1, 0].numpy(), rtol=1e-12, atol=1e-14)
    # passive: the power S^H S gives back never exceeds what goes in (every eigenvalue <= 1)
    eigen = torch.linalg.eigvalsh(s.conj().transpose(-1, -2) @ s)
    assert float(eigen.max()) < 1.0


def test_the_midband_loss_of_the_nominal_design_is_cohns():
    # Cohn: a Chebyshev filter of resonators of unloaded Q loses 4.343 sum(g_k) / (FBW Qu) dB at its centre
    model = ComblineFilter(preset="paper-4", dtype="float64", port_delay_ps=0.0, next_coupling=0.0, **NO_SPREAD)
    units = model.units(torch.tensor([0]))
    f0 = model.plan.centre_mhz
    s = model.s_matrix(torch.zeros(1, model.num_screws, dtype=torch.float64), units, torch.tensor([f0]))
    loss_db = -20 * math.log10(float(s[0, 0, 1, 0].abs()))
    g = chebyshev_g_values(4, 30.0)[1:-1]
    expected = 4.343 * g.sum() / (model.plan.fractional_bandwidth * 3000.0)
    assert loss_db == pytest.approx(expected, rel=0.1)


@pytest.mark.parametrize("preset", ["paper-4", "chebyshev-6", "cavity-12"])
def test_the_nominal_design_meets_its_spec_at_mid_travel(preset):
    model = ComblineFilter(preset=preset, dtype="float64", **NO_SPREAD)
    units = model.units(torch.tensor([3]))  # every unit is the nominal one without a spread
    sweep = model.measure(torch.zeros(1, model.num_screws, dtype=torch.float64), units)
    assert float(model.spec.margin_db(sweep)[0]) >= 3.0
    # and the synthesis is no accident of the spec: detuned by one screw unit it fails
    detuned = model.measure(torch.full((1, model.num_screws), 1.0, dtype=torch.float64), units)
    assert float(model.spec.margin_db(detuned)[0]) < 0


def test_it_shares_the_passband_spec_and_screws_of_the_coupling_matrix_presets():
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    for preset, coupling in (("paper-4", False), ("chebyshev-6", True)):
        combline = ComblineFilter(preset=preset)
        matrix = CouplingMatrixFilter(preset=preset, coupling_screws=coupling)
        assert combline.num_screws == matrix.num_screws and combline.screw_names == matrix.screw_names
        assert combline.spec == matrix.spec
        torch.testing.assert_close(combline.frequencies_mhz, matrix.frequencies_mhz)


def test_a_deeper_resonator_screw_lowers_its_rod_and_bites_harder_deep_in(cheb6):
    units = cheb6.units(torch.tensor([0]))
    positions = torch.tensor([-2.0, -1.0, 0.0, 1.0, 2.0], dtype=torch.float64)
    screws = torch.zeros(5, cheb6.num_screws, dtype=torch.float64)
    screws[:, 2] = positions  # R3
    f = cheb6.resonance_mhz(screws, units)
    rod = f[:, 2]
    assert bool((rod[1:] < rod[:-1]).all())
    shallow, deep = float(rod[0] - rod[1]), float(rod[3] - rod[4])
    # C ~ 1 / (contact - z): the bite between 1 and 2 over the bite between -2 and -1
    zc = cheb6.values["screw_contact"]
    law = (1 / (zc - 2) - 1 / (zc - 1)) / (1 / (zc + 1) - 1 / (zc + 2))
    assert deep / shallow == pytest.approx(law, rel=0.15)
    # the screw's fringe pulls its neighbours a little, the other rods not at all
    assert float(f[4, 1]) < float(f[0, 1]) and float(f[4, 3]) < float(f[0, 3])
    assert abs(float(f[4, 1] - f[0, 1])) < 0.1 * abs(float(rod[4] - rod[0]))
    torch.testing.assert_close(f[:, 0], f[:1, 0].expand(5))


def test_a_coupling_screw_loads_both_its_rods(cheb6):
    units = cheb6.units(torch.tensor([0]))
    screws = torch.zeros(2, cheb6.num_screws, dtype=torch.float64)
    screws[1, cheb6.screw_names.index("C2-3")] = 2.0
    f = cheb6.resonance_mhz(screws, units)
    assert float(f[1, 1]) < float(f[0, 1]) and float(f[1, 2]) < float(f[0, 2])
    torch.testing.assert_close(f[:, 4], f[:1, 4].expand(2))


def test_the_residual_port_delay_is_a_matched_line():
    plain = ComblineFilter(preset="paper-4", dtype="float64", port_delay_ps=0.0, **NO_SPREAD)
    delayed = ComblineFilter(preset="paper-4", dtype="float64", port_delay_ps=20.0, **NO_SPREAD)
    screws = random_screws(plain, 2)
    a = plain.measure(screws, plain.units(torch.arange(2)))
    b = delayed.measure(screws, delayed.units(torch.arange(2)))
    w = 2 * math.pi * plain.frequencies_mhz * 1e6
    tau = 20e-12
    torch.testing.assert_close(b.s11, a.s11 * torch.exp(-2j * w * tau))
    torch.testing.assert_close(b.s21, a.s21 * torch.exp(-2j * w * tau))  # tau at each port
    torch.testing.assert_close(b.s11.abs(), a.s11.abs())


@pytest.mark.parametrize("preset", ["paper-4", "chebyshev-6"])
def test_every_unit_has_a_solved_z_star_that_meets_the_spec(preset):
    model = ComblineFilter(preset=preset, dtype="float64")
    units = model.units(torch.arange(100, 124))
    tuned = model.tuned_screws(units)
    assert bool(units["tuned_found"].all())
    margin = model.spec.margin_db(model.measure(tuned, units))
    assert float(margin.min()) >= 1.0
    torch.testing.assert_close(margin, units["tuned_margin_db"], atol=1e-5, rtol=0)
    assert bool(((tuned >= model.screw_low) & (tuned <= model.screw_high)).all())
    # the units differ: each needs its own positions, a spread of the order of the coupling-matrix presets'
    assert 0.2 < float(tuned.std()) < 1.0
    # and z* is a tuned point, not any passing point: a quarter step off on every screw it fails or loses margin
    off = model.spec.margin_db(model.measure(tuned + 0.25, units))
    assert bool((off < margin).all())


def test_cavity_12_units_have_a_z_star_too():
    model = ComblineFilter(preset="cavity-12")
    units = model.units(torch.arange(3))
    assert bool(units["tuned_found"].all())
    assert model.num_screws == 23
    assert bool((model.spec.margin_db(model.measure(model.tuned_screws(units), units)) >= 0).all())


def test_a_unit_whose_z_star_cannot_be_found_is_reported():
    # couplings ten times as spread as the design's: resonator screws alone cannot tune some units
    model = ComblineFilter(preset="paper-4", dtype="float64", coupling_spread=0.03)
    units = model.units(torch.arange(12))
    missed = ~units["tuned_found"]
    assert bool(missed.any()) and bool(units["tuned_found"].any())
    assert bool((units["tuned_margin_db"][missed] < 0).all())
    with pytest.warns(UntunedUnitsWarning, match=r"seeds \[" + str(int(units["seed"][missed][0]))):
        model.tuned_screws(units)


def test_units_are_pure_functions_of_their_seeds_and_batches_do_not_interact(paper4):
    seeds = torch.tensor([7, 3, 12])
    batch = paper4.units(seeds)
    for k, seed in enumerate(seeds.tolist()):
        alone = paper4.units(torch.tensor([seed]))
        for key in batch.keys():
            assert torch.equal(batch[key][k : k + 1], alone[key]), key
    screws = random_screws(paper4, 3)
    together = paper4.measure(screws, batch)
    rows = torch.cat([paper4.measure(screws[k : k + 1], batch[k : k + 1]).s11 for k in range(3)])
    torch.testing.assert_close(together.s11, rows, rtol=1e-12, atol=1e-14)


def test_the_fit_s_analytic_jacobian_is_the_finite_difference(cheb6):
    units = cheb6.units(torch.arange(2))
    z = random_screws(cheb6, 2, seed=3) * 0.3
    f = cheb6.frequencies_mhz[::20].double()
    s, x = cheb6._solve(z, units, f)
    analytic = cheb6._ds11(z, units, f, x)
    h = 1e-6
    for k in range(cheb6.num_screws):
        step = torch.zeros_like(z)
        step[:, k] = h
        plus, _ = cheb6._solve(z + step, units, f)
        minus, _ = cheb6._solve(z - step, units, f)
        numeric = (plus[..., 0, 0] - minus[..., 0, 0]) / (2 * h)
        torch.testing.assert_close(analytic[..., k], numeric, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("preset, dtype", [("paper-4", "float32"), ("chebyshev-6", "float64")])
def test_it_keeps_the_filter_model_contract(preset, dtype):
    check_filter_model(ComblineFilter, {"preset": preset, "dtype": dtype}, env_steps=2)


def test_it_registers_as_combline_and_a_recipe_table_builds_it(fresh_plugins):
    from tunekit.plugins import registry
    from tunekit.registry import validate_params

    component = registry("filter").get("combline")
    model = component.build(validate_params(component.params, {"preset": "chebyshev-6"}, "filter"))
    assert isinstance(model, ComblineFilter) and model.num_screws == 11


@pytest.mark.parametrize("params, message", [
    ({"preset": "paper4"}, r"unknown combline preset 'paper4'; did you mean 'paper-4'\?"),
    ({"screw_contact": 3.2}, r"filter\.screw_contact: 3\.2 must lie beyond"),
    ({"return_loss_db": 35.0}, r"filter\.return_loss_db: the spec asks 35 dB"),
    ({"gap_spread": -0.1}, r"filter\.gap_spread: Input should be greater than or equal to 0"),
    ({"q_unloaded": 30.0}, r"nominal design misses its spec"),
])
def test_bad_parameters_are_refused_by_name(params, message):
    with pytest.raises(ComblineParameterError, match=message):
        ComblineFilter(**params)


def test_it_runs_on_a_cuda_device_when_there_is_one():
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device here")
    model = ComblineFilter(preset="paper-4", device="cuda")
    cpu = ComblineFilter(preset="paper-4")
    units, units_cpu = model.units(torch.arange(4)), cpu.units(torch.arange(4))
    torch.testing.assert_close(units["tuned_screws"].cpu(), units_cpu["tuned_screws"], atol=1e-4, rtol=0)
    sweep = model.measure(units["tuned_screws"], units)
    assert sweep.s11.device.type == "cuda"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert bool(model.spec.passes(sweep).all())
