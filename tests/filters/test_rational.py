"""The rational start: a coupling matrix from the sweep alone, without the design, that ``extract`` refines."""

import math

import numpy as np
import pytest
import torch

from tunekit.filters import CouplingMatrixFilter
from tunekit.filters.extraction import ExtractionError, Topology, extract
from tunekit.filters.rational import folded_pattern, rational_start, remove_phase, rotate_to_topology
from tunekit.filters.response import normalised_frequency, response
from tunekit.filters.synthesis import chebyshev_chain_matrix, fold, fold_with_rotation

FIXTURE = (0.6, 1.5, -0.4, 1.0)  # a1, b1, a2, b2, rad: cables and reference planes


def _noisy(s, generator, db=0.05, deg=0.5):
    magnitude = db * math.log(10.0) / 20.0 * torch.randn(s.shape, generator=generator, dtype=torch.float64)
    phase = math.radians(deg) * torch.randn(s.shape, generator=generator, dtype=torch.float64)
    return s * torch.exp(magnitude + 1j * phase)


def _measured(matrix, frequencies_mhz, passband_mhz, loss, phase):
    """``(S11, S21, S22)`` of ``matrix`` at the measurement plane (``extract``'s port phase loading)."""
    s = response(matrix, normalised_frequency(frequencies_mhz, *passband_mhz), loss, method="direct")
    return remove_phase(frequencies_mhz, s.s11, s.s21, s.s22, -torch.as_tensor(phase, dtype=torch.float64), passband_mhz)


def _units(preset, n, detuning=0.0, seed=1):
    """A preset's model and ``n`` of its units at random screw positions, resonators detuned further by
    ``detuning`` times a standard normal (normalised units)."""
    model = CouplingMatrixFilter(preset=preset, dtype="float64")
    units = model.units(torch.arange(n) + 100)
    truth = model.matrix(model.sample_screws(n, torch.Generator().manual_seed(seed)), units).double().clone()
    k = torch.arange(1, model.order + 1)
    truth[:, k, k] += detuning * torch.randn(n, model.order, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    return model, truth


def _sweeps(model, truth, noise=False):
    passband = (model.plan.f1_mhz, model.plan.f2_mhz)
    f = model.frequencies_mhz.double()
    loss = 1.0 / (model.plan.fractional_bandwidth * model.values["q_unloaded"])
    phase = torch.tensor(FIXTURE, dtype=torch.float64).expand(truth.shape[0], 4)
    curves = _measured(truth, f, passband, loss, phase)
    if noise:
        generator = torch.Generator().manual_seed(0)
        curves = tuple(_noisy(c, generator) for c in curves)
    return f, passband, curves


def _transversal(matrix: np.ndarray) -> np.ndarray:
    """The transversal form of ``matrix``: its resonator block diagonalised."""
    mu, v = np.linalg.eigh(matrix[1:-1, 1:-1])
    t = np.zeros_like(matrix)
    t[1:-1, 1:-1] = np.diag(mu)
    t[0, 1:-1] = t[1:-1, 0] = matrix[0, 1:-1] @ v
    t[-1, 1:-1] = t[1:-1, -1] = matrix[-1, 1:-1] @ v
    t[0, -1] = t[-1, 0] = matrix[0, -1]
    return t


def _abs_error(topology, matrix, truth):
    """``(n,)`` largest difference of the topology's entries, up to the signs of rows."""
    return (topology.values(matrix).abs() - topology.values(truth).abs()).abs().amax(dim=1)


def _wrapped(angle):
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


@pytest.mark.parametrize("order", [4, 5, 12])
def test_the_folded_pattern_is_what_the_folding_leaves(order):
    rng = np.random.default_rng(order)
    m = rng.normal(size=(order + 2, order + 2))
    m = m + m.T
    m[0, 0] = m[-1, -1] = 0.0
    folded = fold(m)
    nonzero = {(i, j) for i in range(order + 2) for j in range(i, order + 2) if abs(folded[i, j]) > 1e-9}
    assert nonzero == set(folded_pattern(order + 2))


@pytest.mark.parametrize("preset", ["folded-6-2", "cavity-12"])
def test_the_folded_form_of_a_folded_matrix_transversal_is_that_matrix_up_to_the_signs_of_its_rows(preset):
    _, truth = _units(preset, 1)
    m = truth[0].numpy()
    folded, rotation = fold_with_rotation(_transversal(m), tolerance=0.0)
    # a diagonal of +-1 takes one to the other: the signs of the main line say which
    signs = np.sign(np.concatenate(([1.0], np.cumprod(np.sign(np.diag(m, 1)) * np.sign(np.diag(folded, 1))))))
    assert np.allclose(signs[:, None] * folded * signs[None, :], m, atol=1e-9)
    assert np.allclose(rotation @ rotation.T, np.eye(m.shape[0]), atol=1e-12)


def test_the_folded_and_the_topology_matrices_have_the_transversal_response():
    model, truth = _units("cavity-12", 2)
    f, passband, curves = _sweeps(model, truth)
    rs = rational_start(f, *curves, passband_mhz=passband, topology=Topology.of_design(model.design))
    lam = normalised_frequency(f, *passband)
    t = response(rs.transversal, lam, rs.loss, method="direct")
    for matrix in (rs.folded, rs.matrix):
        s = response(matrix, lam, rs.loss, method="direct")
        # a load whose sign the folding flipped flips S21 (the phase loading carries it: a2 + 2 pi)
        assert torch.allclose(s.s11, t.s11, atol=1e-8) and torch.allclose(s.s21.abs(), t.s21.abs(), atol=1e-8)
        assert torch.allclose(s.s22, t.s22, atol=1e-8)
    measured = _measured(rs.folded, f, passband, rs.loss, rs.phase)
    for fitted, data in zip(measured, curves):
        assert torch.allclose(fitted, data, atol=1e-6)


@pytest.mark.parametrize("preset", ["chebyshev-6", "folded-6-2", "cavity-12"])
def test_it_finds_matrix_loss_and_port_phase_of_noisy_lossy_sweeps_without_the_design(preset):
    model, truth = _units(preset, 3)
    f, passband, curves = _sweeps(model, truth, noise=True)
    topology = Topology.of_design(model.design)
    rs = rational_start(f, *curves, passband_mhz=passband, topology=topology)
    # the rational fit reproduces the sweep to its noise (0.05 dB / 0.5 deg: 0.007 rms on |S| ~ 1)
    assert float(rs.fit_rms.max()) < 0.009
    assert float(_abs_error(topology, rs.matrix, truth).max()) < 0.01
    assert float(rs.dropped.max()) < 0.003
    assert torch.allclose(rs.q_unloaded, torch.full_like(rs.q_unloaded, model.values["q_unloaded"]), rtol=0.05)
    # the de-embedded port phase loading is the fixture's
    applied = torch.tensor(FIXTURE, dtype=torch.float64)
    assert float(_wrapped(rs.phase[:, [0, 2]] - applied[[0, 2]]).abs().max()) < 0.02
    assert float((rs.phase[:, [1, 3]] - applied[[1, 3]]).abs().max()) < 0.02


def test_a_noiseless_sweep_comes_back_exactly():
    model, truth = _units("folded-6-2", 2)
    f, passband, curves = _sweeps(model, truth)
    topology = Topology.of_design(model.design)
    rs = rational_start(f, *curves, passband_mhz=passband, topology=topology)
    assert float(rs.fit_rms.max()) < 1e-8
    assert float(_abs_error(topology, rs.matrix, truth).max()) < 1e-7


def test_extract_from_it_recovers_strongly_detuned_units_that_the_design_start_loses():
    model, truth = _units("chebyshev-6", 6, detuning=0.8)
    f, passband, curves = _sweeps(model, truth)
    topology = Topology.of_design(model.design)
    kw = dict(passband_mhz=passband, design=model.design, q_unloaded=model.values["q_unloaded"], topology=topology,
              restarts=0)
    from_design = extract(f, *curves, **kw)
    assert not bool(from_design.reliable.all()), "some of these units are beyond the design start's basin"
    rs = rational_start(f, *curves, passband_mhz=passband, topology=topology)
    fit = extract(f, *curves, **kw, start=rs.matrix, start_phase=rs.phase, start_loss=rs.loss)
    assert bool(fit.reliable.all())
    assert float(_abs_error(topology, fit.matrix, truth).max()) < 1e-4


def test_without_s22_it_fits_s11_and_s21():
    model, truth = _units("folded-6-2", 3)
    f, passband, (s11, s21, _) = _sweeps(model, truth, noise=True)
    topology = Topology.of_design(model.design)
    rs = rational_start(f, s11, s21, None, passband_mhz=passband, topology=topology)
    assert float(_abs_error(topology, rs.matrix, truth).max()) < 0.015


def test_a_topology_outside_the_folded_pattern_is_reached_by_a_rotation_search():
    m = chebyshev_chain_matrix(4, 20.0)
    m[1, 3] = m[3, 1] = -0.35  # a trisection 1-2-3: (1, 3) is not in the folded form
    m[2, 2] = 0.2
    topology = Topology.of_design(m)
    assert not set(topology.entries) <= set(folded_pattern(6))
    f = torch.linspace(930.0, 1120.0, 301, dtype=torch.float64)
    passband = (1000.0, 1050.0)
    curves = _measured(torch.as_tensor(m)[None], f, passband, 0.01, torch.zeros(1, 4, dtype=torch.float64))
    rs = rational_start(f, *curves, passband_mhz=passband, topology=topology)
    assert float(rs.dropped[0]) < 1e-6
    assert float(_abs_error(topology, rs.matrix, torch.as_tensor(m)[None]).max()) < 1e-6
    # the search itself says when a topology cannot hold a response: a chain cannot make the zero
    _, left = rotate_to_topology(rs.folded[0].numpy(), Topology.of_design(chebyshev_chain_matrix(4, 20.0)))
    assert left > 0.05


def test_it_says_what_it_needs():
    model, truth = _units("folded-6-2", 1)
    f, passband, curves = _sweeps(model, truth)
    with pytest.raises(ExtractionError, match="order= or topology="):
        rational_start(f, *curves, passband_mhz=passband)
    with pytest.raises(ExtractionError, match="does not match"):
        rational_start(f, *curves, passband_mhz=passband, topology=Topology.of_design(model.design), order=5)
    with pytest.raises(ExtractionError, match="needs S21"):
        rational_start(f, curves[0], None, None, passband_mhz=passband, order=6)
    with pytest.raises(ExtractionError, match="fit window holds"):
        rational_start(f, *curves, passband_mhz=passband, order=6, fit_window_mhz=(930.0, 940.0))
