"""Target units: the base filter seen through its own screws, exactly invertible, every base state reachable."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tunekit.errors import TunekitError
from tunekit.filters import CouplingMatrixFilter
from tunekit.transfer.targets import TargetFilter

PAPER_FACTORS = [0.5, 1.0, 1.5, 0.25]


@pytest.fixture(scope="module")
def paper4():
    return CouplingMatrixFilter(preset="paper-4", dtype="float64")


def test_the_papers_scaled_unit_is_the_old_unit_at_scaled_positions(paper4):
    target = TargetFilter(paper4, factors=PAPER_FACTORS)
    units = paper4.units(torch.tensor([0]))
    z = paper4.sample_screws(8, torch.Generator().manual_seed(0)) / torch.tensor(PAPER_FACTORS, dtype=torch.float64)
    new, old = target.measure(z, units.expand(8)), paper4.measure(z * torch.tensor(PAPER_FACTORS), units.expand(8))
    assert torch.allclose(new.s11, old.s11) and torch.allclose(new.s21, old.s21)
    # the new range is the preimage of the old one: screw 4 (factor 0.25) turns over [-12, 12]
    assert target.screw_high.tolist() == pytest.approx([6.0, 3.0, 2.0, 12.0])
    assert target.screw_low.tolist() == pytest.approx([-6.0, -3.0, -2.0, -12.0])
    # the tuned unit sits where the old one is tuned, in new coordinates
    assert torch.allclose(target.tuned_screws(units) * torch.tensor(PAPER_FACTORS, dtype=torch.float64),
                          paper4.tuned_screws(units))


@settings(max_examples=40, deadline=None)
@given(warp=st.floats(0.0, 0.95), shift=st.floats(-0.5, 0.5), factor=st.floats(0.2, 2.0),
       u=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_the_warp_is_monotone_exactly_invertible_and_fixes_the_range(paper4, warp, shift, factor, u):
    target = TargetFilter(paper4, factors=[factor, -factor, 1.0, 0.5], shift=[shift, 0.0, -shift, 0.0], warp=warp)
    low, high = target.screw_low, target.screw_high
    z = (low + (high - low) * torch.tensor(u, dtype=torch.float64))[None]
    back = target.from_base(target.to_base(z))
    assert torch.allclose(back, z, atol=1e-9)
    edges = target.to_base(torch.stack([low, high]))
    assert torch.allclose(edges.sort(dim=0).values, torch.stack([paper4.screw_low, paper4.screw_high]), atol=1e-9)
    # monotone along each screw: a small step never reverses the base position
    step = target.to_base(z + 1e-4 * (high - low)) - target.to_base(z)
    direction = torch.sign(torch.tensor([factor, -factor, 1.0, 0.5], dtype=torch.float64))
    assert bool((step * direction >= 0).all())


def test_the_warp_is_nonlinear_by_the_stated_amount(paper4):
    target = TargetFilter(paper4, warp=0.5)
    z = torch.linspace(-3, 3, 601, dtype=torch.float64)[:, None].expand(-1, 4)
    deviation = (target.to_base(z) - z).abs().amax(dim=0)
    assert deviation.tolist() == pytest.approx([0.5 * 3 / math.pi] * 4, rel=1e-3)


def test_noise_has_the_stated_level(paper4):
    target = TargetFilter(paper4, noise_db=-40.0, noise_seed=1)
    units = paper4.units(torch.tensor([0])).expand(400)
    z = torch.zeros(400, 4, dtype=torch.float64)
    noise = target.measure(z, units).s11 - paper4.measure(z, units).s11
    assert 20 * math.log10(float(noise.abs().pow(2).mean().sqrt())) == pytest.approx(-40.0, abs=0.5)


def test_another_unit_seed_is_another_individual(paper4):
    target = TargetFilter(paper4)
    a, b = target.tuned_screws(target.units(torch.tensor([0]))), target.tuned_screws(target.units(torch.tensor([7])))
    assert not torch.allclose(a, b)


@pytest.mark.parametrize("kwargs, message", [
    ({"factors": [1.0, 2.0]}, r"factors has 2 values, but the filter has 4 screws \(R1, R2, R3, R4\)"),
    ({"shift": [0.0] * 5}, "shift has 5 values"),
    ({"factors": [1.0, 0.0, 1.0, 1.0]}, "a factor of 0"),
    ({"warp": 1.0}, r"warp = 1.0: must lie in \[0, 1\)"),
])
def test_a_target_that_does_not_fit_the_filter_is_refused(paper4, kwargs, message):
    with pytest.raises(TunekitError, match=message):
        TargetFilter(paper4, **kwargs)
