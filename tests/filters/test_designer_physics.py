"""Designer physics of ``coupling-matrix``: per-resonator Q, non-resonating nodes, input/output
coupling screws, parasitic couplings and waveguide dispersion, each against an independent
computation (a float64 numpy solve per frequency point, power conservation, a Kron reduction)."""

import math

import numpy as np
import pytest
import torch

from tunekit.filters.coupling_matrix import CouplingMatrixFilter, FilterParameterError
from tunekit.filters.designer import guide_coupling_scale, uncoupled_pairs
from tunekit.filters.response import response


def numpy_solve(matrix, lam, losses, non_resonating=(), coupling_scale=None):
    """``A(lam) = lam W - jR + M - jG`` solved point by point in numpy: (S11, S21, S22) of one matrix."""
    m = np.asarray(matrix, dtype=float)
    size = m.shape[0]
    w = np.ones(size)
    w[0] = w[-1] = 0.0
    for k in non_resonating:
        w[k] = 0.0
    r = np.zeros(size)
    r[0] = r[-1] = 1.0
    g = np.zeros(size)
    g[1:-1] = losses
    out = np.zeros((3, len(lam)), dtype=complex)
    for p, x in enumerate(lam):
        mp = m.copy()
        if coupling_scale is not None:
            off = ~np.eye(size, dtype=bool)
            mp[off] *= coupling_scale[p]
        a = np.diag(x * w - 1j * r - 1j * g) + mp
        inv = np.linalg.inv(a)
        out[:, p] = 1 + 2j * inv[0, 0], -2j * inv[-1, 0], 1 + 2j * inv[-1, -1]
    return out


def random_matrix(generator, order=4):
    size = order + 2
    m = torch.zeros(size, size, dtype=torch.float64)
    for i in range(size - 1):
        m[i, i + 1] = 0.8 + 0.4 * torch.rand((), generator=generator, dtype=torch.float64)
    m[1, 4] = -0.1
    m[1:-1, 1:-1] += torch.diag(0.3 * torch.randn(order, generator=generator, dtype=torch.float64))
    return m + m.T - torch.diag(torch.diag(m))


# -- per-resonator unloaded Q ---------------------------------------------------------------


def test_per_resonator_loss_matches_a_numpy_solve_and_the_direct_path():
    generator = torch.Generator().manual_seed(5)
    matrices = torch.stack([random_matrix(generator) for _ in range(6)])
    losses = 0.005 + 0.05 * torch.rand(6, 4, generator=generator, dtype=torch.float64)
    lam = torch.linspace(-3, 3, 61, dtype=torch.float64)
    fast = response(matrices, lam, losses)  # auto: the complex-eigendecomposition path
    direct = response(matrices, lam, losses, method="direct")
    for i in range(6):
        want = numpy_solve(matrices[i].numpy(), lam.numpy(), losses[i].numpy())
        for got, ref in zip(fast, want):
            np.testing.assert_allclose(got[i].numpy(), ref, rtol=0, atol=1e-12)
    for a, b in zip(fast, direct):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_equal_per_resonator_q_is_the_uniform_q_and_a_poor_resonator_costs_insertion_loss():
    uniform = CouplingMatrixFilter(dtype="float64")
    listed = CouplingMatrixFilter(q_unloaded=[3000.0] * 4, dtype="float64")
    # a lossy resonator absorbs, so a detuned corner reflects less: its screws must bite a little harder
    poor = CouplingMatrixFilter(
        q_unloaded=[3000.0, 500.0, 3000.0, 3000.0], return_loss_db=15.0, sensitivity=0.4, dtype="float64"
    )
    design = uniform.ideal_matrix[None]
    a, b, c = uniform.sweep(design), listed.sweep(design), poor.sweep(design)
    torch.testing.assert_close(a.s21, b.s21, rtol=0, atol=1e-12)
    centre = a.s21.shape[1] // 2
    assert float(c.s21_db()[0, centre]) < float(a.s21_db()[0, centre]) - 0.1
    dissipated = 1 - c.s11.abs() ** 2 - c.s21.abs() ** 2
    assert bool((dissipated > 0).all())  # passive: a lossy network never gives power back


def test_q_list_of_the_wrong_length_is_refused():
    with pytest.raises(FilterParameterError, match=r"filter\.q_unloaded: 3 values for 4 resonators"):
        CouplingMatrixFilter(q_unloaded=[3000.0, 3000.0, 3000.0])


# -- non-resonating nodes -------------------------------------------------------------------


def _with_nrn(design: np.ndarray, reactance: float = -2.0) -> np.ndarray:
    """``design`` with its coupling M23 realised through a non-resonating node between 2 and 3.

    Eliminating the NRN x (no frequency term) is exact: ``M_ij -> M_ij - M_ix M_xj / M_xx``. With
    ``M_2x = M_x3 = a`` and ``M_xx = B``, ``-a^2/B = M23`` and the self terms gain ``-a^2/B``, which
    the extended matrix pre-compensates.
    """
    a = math.sqrt(-design[2, 3] * reactance)
    size = design.shape[0]
    ext = np.zeros((size + 1, size + 1))
    old = [0, 1, 2, 4, 5, 6]  # S, 1, 2, 3, 4, L of the extended matrix; the NRN is node 3
    ext[np.ix_(old, old)] = design
    ext[2, 4] = ext[4, 2] = 0.0
    ext[3, 3] = reactance
    ext[2, 3] = ext[3, 2] = ext[3, 4] = ext[4, 3] = a
    ext[2, 2] += a * a / reactance
    ext[4, 4] += a * a / reactance
    return ext


def test_a_non_resonating_node_gives_the_response_of_its_kron_reduction():
    plain = CouplingMatrixFilter(dtype="float64")
    ext = _with_nrn(plain.design)
    nrn = CouplingMatrixFilter(matrix=ext.tolist(), non_resonating=[3], dtype="float64")
    assert nrn.screw_names == ["R1", "R2", "N3", "R4", "R5"]
    want, got = plain.sweep(plain.ideal_matrix[None]), nrn.sweep(nrn.ideal_matrix[None])
    for a, b in ((want.s11, got.s11), (want.s21, got.s21), (want.s22, got.s22)):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-11)
    lossless = numpy_solve(ext, plain.lam.numpy(), np.zeros(5), non_resonating=[3])
    np.testing.assert_allclose(np.abs(lossless[0]) ** 2 + np.abs(lossless[1]) ** 2, 1.0, atol=1e-12)
    direct = response(torch.as_tensor(ext)[None], plain.lam, 0.0, non_resonating=torch.tensor([0, 0, 1, 0, 0], dtype=torch.bool))
    np.testing.assert_allclose(direct.s11[0].numpy(), lossless[0], atol=1e-12)


def test_non_resonating_nodes_need_an_explicit_matrix_and_must_exist():
    with pytest.raises(FilterParameterError, match=r"non_resonating: needs an explicit filter\.matrix"):
        CouplingMatrixFilter(non_resonating=[2])
    ext = _with_nrn(CouplingMatrixFilter().design)
    with pytest.raises(FilterParameterError, match=r"node 9 does not exist; valid: 1\.\.5"):
        CouplingMatrixFilter(matrix=ext.tolist(), non_resonating=[9])


# -- input/output coupling screws ------------------------------------------------------------


def test_port_coupling_screws_move_the_input_and_output_couplings():
    # sensitivity 0.4: at paper-4's 0.35 a unit 2 sigma out stays at 3.06 dB at the low corner
    model = CouplingMatrixFilter(port_coupling_screws=True, dtype="float64", sensitivity_spread=0.0, sensitivity=0.4)
    assert model.screw_names == ["R1", "R2", "R3", "R4", "CS-1", "C4-L"]
    units = model.units([3])
    tuned = model.tuned_screws(units)
    at_tuned = model.matrix(tuned, units)[0]
    moved = tuned.clone()
    moved[0, 4] += 1.0
    change = model.matrix(moved, units)[0] - at_tuned
    k = model.values["coupling_sensitivity"]
    z = float(tuned[0, 4])
    # the screw law integrated from z* to z* + 1: rate k (1 + nonlinearity * z) per screw unit
    travel = 1.0 + model.values["nonlinearity"] * 0.5 * ((z + 1.0) ** 2 - z**2)
    assert float(abs(at_tuned[0, 1] + change[0, 1]) - abs(at_tuned[0, 1])) == pytest.approx(k * travel)
    assert float(change[1, 1]) == pytest.approx(model.values["loading"] * k * travel)
    untouched = torch.ones_like(change, dtype=torch.bool)
    untouched[0, 1] = untouched[1, 0] = untouched[1, 1] = False
    assert float(change[untouched].abs().max()) == 0.0
    with pytest.raises(FilterParameterError, match="plus 2 input/output coupling screws"):
        CouplingMatrixFilter(port_coupling_screws=True, num_screws=4)


# -- parasitic couplings ---------------------------------------------------------------------


def test_parasitic_couplings_appear_only_where_the_design_has_none_with_their_spread():
    model = CouplingMatrixFilter(preset="chebyshev-8", parasitic_coupling=0.01, coupling_error=0.0, dtype="float64")
    plain = CouplingMatrixFilter(preset="chebyshev-8", coupling_error=0.0, dtype="float64")
    seeds = torch.arange(400)
    error = model.units(seeds)["coupling_error"]
    assert float(plain.units(seeds)["coupling_error"].abs().max()) == 0.0
    pairs = uncoupled_pairs(model.design)
    assert len(pairs) == 21  # 8 resonators: 28 pairs less the 7 of the chain
    rows, cols = zip(*pairs)
    values = error[:, list(rows), list(cols)]
    assert float(values.std()) == pytest.approx(0.01, rel=0.05)
    mask = torch.zeros_like(error[0], dtype=torch.bool)
    mask[list(rows), list(cols)] = mask[list(cols), list(rows)] = True
    assert float(error[:, ~mask].abs().max()) == 0.0
    torch.testing.assert_close(error, error.transpose(1, 2))
    torch.testing.assert_close(model.units(seeds[7:9])["coupling_error"], error[7:9])  # per seed, any batch


# -- waveguide dispersion --------------------------------------------------------------------


def test_dispersive_couplings_follow_the_guide_wavelength_and_conserve_power():
    model = CouplingMatrixFilter(dispersion_cutoff_mhz=500.0, q_unloaded=math.inf, dtype="float64")
    f = model.frequencies_mhz
    f0 = model.plan.centre_mhz
    want_scale = np.sqrt(f.numpy() ** 2 - 500.0**2) / math.sqrt(f0**2 - 500.0**2)
    np.testing.assert_allclose(model.coupling_scale.numpy(), want_scale, rtol=1e-14)
    assert float(guide_coupling_scale(torch.tensor([f0]), f0, 500.0)) == pytest.approx(1.0)
    sweep = model.sweep(model.ideal_matrix[None])
    ref = numpy_solve(model.design, model.lam.numpy(), np.zeros(4), coupling_scale=want_scale)
    np.testing.assert_allclose(sweep.s11[0].numpy(), ref[0], atol=1e-12)
    np.testing.assert_allclose(sweep.s21[0].numpy(), ref[1], atol=1e-12)
    power = sweep.s11.abs() ** 2 + sweep.s21.abs() ** 2
    torch.testing.assert_close(power, torch.ones_like(power), rtol=0, atol=1e-12)
    plain = CouplingMatrixFilter(q_unloaded=math.inf, dtype="float64").sweep(model.ideal_matrix[None])
    assert float((plain.s21 - sweep.s21).abs().max()) > 1e-3  # the option does change the response


def test_a_cutoff_inside_the_sweep_is_refused():
    with pytest.raises(FilterParameterError, match=r"dispersion_cutoff_mhz: 730 MHz is not below the sweep start"):
        CouplingMatrixFilter(dispersion_cutoff_mhz=730.0)


def test_auto_picks_the_path_each_option_needs_and_a_wrong_choice_is_refused():
    m = random_matrix(torch.Generator().manual_seed(1))[None]
    lam = torch.linspace(-2, 2, 9, dtype=torch.float64)
    losses = torch.full((1, 4), 0.01, dtype=torch.float64)
    with pytest.raises(ValueError, match="method='eig' or 'direct'"):
        response(m, lam, losses, method="fast")
    with pytest.raises(ValueError, match="need method='direct'"):
        response(m, lam, 0.01, method="eig", coupling_scale=torch.ones(9, dtype=torch.float64))
    uniform = response(m, lam, 0.01)  # the fast path
    for a, b in zip(uniform, response(m, lam, losses, method="eig")):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    for a, b in zip(uniform, response(m, lam, 0.01, coupling_scale=torch.ones(9, dtype=torch.float64))):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
