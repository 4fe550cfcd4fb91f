"""The measured filter model: exact on measured states, inverse-distance blends between, refuses the unmeasured."""

import numpy as np
import pytest
import torch

from tests.data.helpers import sample_easy
from tunekit.data.dataset import Dataset, write_dataset
from tunekit.errors import TunekitError
from tunekit.filters.base import Spec
from tunekit.data.measured import MeasuredFilter, OutsideMeasuredHullError
from tunekit.recipe import recipe_from_dict
from tunekit.testing import check_filter_model


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    return sample_easy(tmp_path_factory.mktemp("measured") / "pairs.h5", 400)


def grid_dataset(tmp_path, s11=None) -> str:
    """Four states on the corners of the unit square, each with a constant S11."""
    screws = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    s11 = np.array([[0.1], [0.2], [0.3j], [0.4 - 0.1j]]) * np.ones((1, 3)) if s11 is None else s11
    data = Dataset([1.0, 2.0, 3.0], screws, s11, None, ["a", "b"], [0, 0], [1, 1], spec=Spec((1.5, 2.5), 20.0))
    return str(write_dataset(tmp_path / "grid.h5", data))


def test_exact_on_every_measured_state(pairs):
    model = recipe_from_dict({"filter": {"kind": "measured", "path": str(pairs.path)}}).build("filter")
    sweep = model.measure(torch.as_tensor(pairs.screws), model.units(torch.zeros(pairs.num_pairs, dtype=torch.int64)))
    np.testing.assert_array_equal(sweep.s11.numpy(), pairs.s11)
    np.testing.assert_array_equal(sweep.s21.numpy(), pairs.s21)


def test_inverse_distance_weights_between_states(tmp_path):
    model = MeasuredFilter(grid_dataset(tmp_path), neighbours=2, power=2.0, max_distance=1.0)
    # a quarter of the way from (0, 0) to (1, 0): distances 0.25 and 0.75, weights 16 : 16/9
    sweep = model.measure(torch.tensor([[0.25, 0.0]], dtype=torch.float64))
    np.testing.assert_allclose(sweep.s11[0].numpy(), (0.1 * 16 + 0.2 * 16 / 9) / (16 + 16 / 9), rtol=1e-12)
    # the centre is as far from all four: the plain complex mean
    centre = MeasuredFilter(grid_dataset(tmp_path), neighbours=4, max_distance=1.0).measure(torch.tensor([[0.5, 0.5]]))
    np.testing.assert_allclose(centre.s11[0, 0].item(), (0.1 + 0.2 + 0.3j + 0.4 - 0.1j) / 4, rtol=1e-12)


def test_outside_the_measured_box_is_refused_or_clamped_with_a_warning(tmp_path):
    path = grid_dataset(tmp_path)
    with pytest.raises(OutsideMeasuredHullError, match=r"1 of 2 screw states are outside the box.*row 1: a=1.2, b=0.5"
                                                       r".*a \[0, 1\].*beyond_hull"):
        MeasuredFilter(path).measure(torch.tensor([[0.5, 0.5], [1.2, 0.5]]))
    clamp = MeasuredFilter(path, beyond_hull="clamp", neighbours=1)
    with pytest.warns(UserWarning, match="clamped"):
        sweep = clamp.measure(torch.tensor([[1.5, -0.5]]))
    np.testing.assert_allclose(sweep.s11[0].numpy(), 0.2)  # the corner (1, 0)


def test_far_from_every_measurement_is_refused(pairs):
    model = MeasuredFilter(str(pairs.path), max_distance=0.01)
    state = torch.as_tensor(pairs.screws[:1]) + 0.3
    with pytest.raises(OutsideMeasuredHullError, match=r"farther than max_distance = 0.01 screw ranges.*nearest measurement"):
        model.measure(state)
    assert model.measure(torch.as_tensor(pairs.screws[:1])).s11.shape == (1, 41)


def test_the_default_distance_rule_admits_the_sampled_box(pairs):
    model = MeasuredFilter(str(pairs.path))
    generator = torch.Generator().manual_seed(1)
    states = model.screw_low + (model.screw_high - model.screw_low) * torch.rand(2000, 2, generator=generator, dtype=torch.float64)
    assert model.measure(states).s11.shape == (2000, 41)


def test_it_passes_the_filter_model_contract(pairs):
    check_filter_model(MeasuredFilter, {"path": str(pairs.path)}, tuned_meets_spec=False)


def test_duplicate_states_and_a_missing_spec_are_refused(tmp_path):
    data = Dataset([1.0, 2.0], [[0.0], [0.0], [1.0]], np.zeros((3, 2)), None, ["a"], [0.0], [1.0])
    write_dataset(tmp_path / "dup.h5", data)
    with pytest.raises(TunekitError, match=r"dup.h5': pairs 0 and 1 have the same screw state"):
        MeasuredFilter(str(tmp_path / "dup.h5"))
    write_dataset(tmp_path / "nospec.h5", data.subset([1, 2]))
    with pytest.raises(TunekitError, match=r"carries no spec; give filter.passband_mhz"):
        MeasuredFilter(str(tmp_path / "nospec.h5"))
    model = MeasuredFilter(str(tmp_path / "nospec.h5"), passband_mhz=(1.0, 2.0), return_loss_db=15)
    assert model.spec == Spec((1.0, 2.0), 15)
    with pytest.raises(TunekitError, match=r"has 1 screws \(a\) but the recipe's filter.num_screws is 2"):
        MeasuredFilter(str(tmp_path / "nospec.h5"), num_screws=2, passband_mhz=(1.0, 2.0))
