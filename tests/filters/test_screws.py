"""The screw model and the seeded manufacturing of units."""

import math

import numpy as np
import pytest
import torch

from tunekit.filters.screws import (
    build_screw_model,
    hash_normal,
    hash_uniform,
    inner_couplings,
    manufacture,
    monotonic_problems,
    screw_basis,
    screw_matrix,
)
from tunekit.filters.synthesis import chebyshev_chain_matrix, generalised_chebyshev_matrix

IDEAL = chebyshev_chain_matrix(4, 25.0)


def model(coupling_screws=False, **kw):
    count = 4 + (3 if coupling_screws else 0)
    args = dict(sensitivity=0.2, leakage=0.15, coupling_sensitivity=0.05, loading=0.3, nonlinearity=0.1,
                limits=[(-3.0, 3.0)] * count)
    args.update(kw)
    return build_screw_model(IDEAL, coupling_screws=coupling_screws, **args)


def units(seeds, screw_model, **kw):
    args = dict(offset_spread=1.0, sensitivity_spread=0.1, coupling_error=0.01, tuned_margin=1.0,
                dtype=torch.float64, device=torch.device("cpu"))
    args.update(kw)
    return manufacture(torch.as_tensor(seeds), IDEAL, screw_model, **args)


def test_hash_is_a_pure_function_of_seed_stream_and_index():
    seeds = torch.tensor([0, 1, -1, 2**40 + 7, -(2**62)])
    a = hash_uniform(seeds, 3, 16)
    assert torch.equal(a, hash_uniform(seeds, 3, 16))
    assert torch.equal(a[2:3], hash_uniform(seeds[2:3], 3, 16))  # batch composition does not matter
    assert torch.equal(a[:, :5], hash_uniform(seeds, 3, 5))  # nor how many are drawn
    assert not torch.equal(a, hash_uniform(seeds, 4, 16))  # streams are independent
    assert len(set(a.flatten().tolist())) == a.numel()
    assert ((a > 0) & (a < 1)).all()


def test_hashed_numbers_are_uniform_and_normal():
    u = hash_uniform(torch.arange(20000), 0, 8).flatten()
    assert abs(u.mean().item() - 0.5) < 0.005 and abs(u.var().item() - 1 / 12) < 0.002
    # Kolmogorov-Smirnov distance well under the 0.1 % critical value 1.95 / sqrt(n)
    ks = (torch.sort(u).values - torch.arange(1, u.numel() + 1) / u.numel()).abs().max().item()
    assert ks < 1.95 / math.sqrt(u.numel())
    z = hash_normal(torch.arange(20000), 1, 4).flatten()
    assert abs(z.mean().item()) < 0.02 and abs(z.std().item() - 1) < 0.02
    assert abs((z.abs() < 1).double().mean().item() - 0.6827) < 0.01


def test_units_are_reproducible_and_differ_across_seeds():
    screws = model()
    a, b = units([5, 6, 7], screws), units([7, 5], screws)
    for key in ("tuned_screws", "sensitivity", "coupling_error"):
        assert torch.equal(a[key][0], b[key][1]) and torch.equal(a[key][2], b[key][0])
        assert not torch.equal(a[key][0], a[key][1])


def test_tuned_positions_respect_the_margin_inside_the_limits():
    u = units(torch.arange(2000), model(), offset_spread=3.0)
    assert u["tuned_screws"].abs().max() <= 2.0
    assert u["tuned_screws"].std() > 1.0


def test_zero_spread_gives_the_nominal_unit():
    u = units(torch.arange(5), model(), offset_spread=0.0, sensitivity_spread=0.0, coupling_error=0.0)
    assert (u["tuned_screws"] == 0).all() and (u["sensitivity"] == 1).all() and (u["coupling_error"] == 0).all()


def test_the_matrix_at_the_tuned_positions_is_the_design_plus_the_coupling_error():
    screws = model(coupling_screws=True)
    u = units(torch.arange(8), screws)
    ideal = torch.as_tensor(IDEAL)
    m = screw_matrix(u["tuned_screws"], u, ideal, screw_basis(screws, torch.float64, torch.device("cpu")))
    assert torch.equal(m, ideal + u["coupling_error"])
    # the error sits on the couplings of the design only, symmetric, about 1 % of each
    err = u["coupling_error"]
    assert torch.equal(err, err.mT)
    assert (err[:, torch.as_tensor(IDEAL) == 0] == 0).all()
    rel = (err[:, IDEAL != 0] / torch.as_tensor(IDEAL[IDEAL != 0])).abs()
    assert 0.002 < rel.mean() < 0.02


def test_the_model_is_a_quadratic_in_z_whose_curvature_is_the_depth_law():
    # M(z) = M0 + dM + sum z_k D'_k + 0.5 sum z_k^2 Q'_k with D' = s D, Q' = s Q: by finite differences
    screws = model(coupling_screws=True)
    u = units([3], screws)
    basis = screw_basis(screws, torch.float64, torch.device("cpu"))
    ideal = torch.as_tensor(IDEAL)
    f = lambda z: screw_matrix(z[None], u, ideal, basis)[0]
    z0 = torch.zeros(7, dtype=torch.float64)
    s = u["sensitivity"][0]
    for k in range(7):
        e = torch.zeros(7, dtype=torch.float64)
        e[k] = 1.0
        second = f(z0 + e) - 2 * f(z0) + f(z0 - e)
        assert torch.allclose(second, s[k] * torch.as_tensor(screws.curvature[k]), atol=1e-12)
        # the rate at depth z is s D (1 + nonlinearity z), whatever the unit's tuned position
        for depth in (-2.5, 0.0, 2.5):
            h = 1e-4
            at = z0.clone()
            at[k] = depth
            rate = (f(at + h * e) - f(at - h * e)) / (2 * h)
            expected = s[k] * torch.as_tensor(screws.derivative[k]) * (1 + 0.1 * depth)
            assert torch.allclose(rate, expected, atol=1e-9)
        # the term of one screw does not depend on another screw's position
        other = torch.zeros(7, dtype=torch.float64)
        other[(k + 1) % 7] = 1.7
        assert torch.allclose(f(other + e) - f(other), f(e) - f(z0), atol=1e-12)


def test_monotonic_screws_are_exactly_those_whose_rate_stays_positive_at_both_limits():
    low, high = np.array([-3.0, -2.0]), np.array([3.0, 4.0])
    assert monotonic_problems(0.33, low, high) == [] and monotonic_problems(-0.24, low, high) == []
    (problem,) = monotonic_problems(0.34, low, high)
    assert "filter.nonlinearity: 0.34" in problem and "-0.3333 < nonlinearity < 0.3333" in problem
    (problem,) = monotonic_problems(-0.26, low, high)
    assert "at z = 4" in problem and "< 0.25" in problem
    # and a screw the check passes never turns back: its resonance moves one way over the whole travel
    screws = model(nonlinearity=0.33)
    u = units([1], screws)
    u["tuned_screws"][0, 0] = 2.0  # a unit tuned near one end of the travel
    basis = screw_basis(screws, torch.float64, torch.device("cpu"))
    z = torch.zeros(601, 4, dtype=torch.float64)
    z[:, 0] = torch.linspace(-3, 3, 601, dtype=torch.float64)
    m11 = screw_matrix(z, u, torch.as_tensor(IDEAL), basis)[:, 1, 1]
    assert (m11.diff() > 0).all()
    # the old law, quadratic around z*, turned this screw back within the travel
    d = u["sensitivity"][0, 0] * (z[:, 0] - u["tuned_screws"][0, 0])
    assert not ((d + 0.5 * 0.33 * d * d).diff() > 0).all()


def test_a_tuning_screw_moves_its_resonator_and_leaks_onto_its_couplings():
    screws = model(coupling_screws=True)
    d = screws.derivative
    assert screws.names[:4] == ["R1", "R2", "R3", "R4"] and screws.names[4:] == ["C1-2", "C2-3", "C3-4"]
    r2 = d[1]
    assert r2[2, 2] == pytest.approx(0.2)
    assert abs(r2[1, 2]) == pytest.approx(0.15 * 0.2) and abs(r2[2, 3]) == pytest.approx(0.15 * 0.2)
    assert np.count_nonzero(r2) == 5  # diagonal plus two symmetric couplings
    c23 = d[5]
    assert c23[2, 3] == c23[3, 2] == pytest.approx(0.05)
    assert c23[2, 2] == c23[3, 3] == pytest.approx(0.3 * 0.05)
    assert np.count_nonzero(c23) == 4


def test_inner_couplings_include_cross_couplings():
    folded = generalised_chebyshev_matrix(4, 22.0, [-1.8, 1.8])
    assert inner_couplings(folded) == [(1, 2), (1, 4), (2, 3), (3, 4)]


def test_a_batch_one_unit_serves_every_row():
    screws = model()
    u = units([9], screws)
    basis = screw_basis(screws, torch.float64, torch.device("cpu"))
    z = torch.randn(5, 4, dtype=torch.float64)
    m = screw_matrix(z, u, torch.as_tensor(IDEAL), basis)
    assert m.shape == (5, 6, 6)
    assert torch.allclose(m[3], screw_matrix(z[3:4], u, torch.as_tensor(IDEAL), basis)[0], atol=1e-14, rtol=0)
