"""The inverse model: a measured curve -> the old unit's screw positions, to a stated error."""

import pytest
import torch

from tunekit.errors import TunekitError
from tunekit.settings import InverseSettings
from tunekit.filters import CouplingMatrixFilter
from tunekit.transfer.inverse import InverseModel, curve_inputs

SMALL = dict(hidden=[64, 64], components=32, epochs=60, patience=10)


@pytest.fixture(scope="module")
def easy_pairs():
    """1500 uniformly random states of easy-2's unit 0 and their sweeps."""
    model = CouplingMatrixFilter(preset="easy-2")
    units = model.units(torch.tensor([0]))
    z = model.sample_screws(1500, torch.Generator().manual_seed(0))
    return model, z, model.measure(z, units.expand(1500))


def fit(model, z, sweep, inputs):
    inverse = InverseModel(model.num_screws, 101, model.screw_low, model.screw_high,
                           InverseSettings(inputs=inputs, **SMALL))
    return inverse, inverse.fit(curve_inputs(sweep.s11, sweep.s21, inputs), z, seed=0)


def test_complex_s11_pins_the_screws_to_a_twentieth_of_a_screw_unit(easy_pairs):
    model, z, sweep = easy_pairs
    _, report = fit(model, z, sweep, "s11")
    assert report["validation_pairs"] == 225 and report["train_pairs"] == 1275
    assert report["validation_rmse"] < 0.1  # screw range is 6 wide: under 2 % of it
    assert report["validation_rmse_fraction_of_range"] < 0.02


def test_without_the_phase_a_mirror_image_state_looks_the_same(easy_pairs):
    """|S11| = |S22| for a lossless symmetric design, so a dB-only model cannot tell a state from its mirror."""
    model, z, sweep = easy_pairs
    _, with_phase = fit(model, z, sweep, "s11")
    _, db_only = fit(model, z, sweep, "s11-db")
    assert db_only["validation_rmse"] > 5 * with_phase["validation_rmse"]


def test_a_saved_inverse_model_predicts_the_same(easy_pairs):
    model, z, sweep = easy_pairs
    inverse, _ = fit(model, z[:300], sweep[:300], "s11")
    again = InverseModel.from_state_dict(inverse.state_dict())
    x = curve_inputs(sweep.s11[:20], None, "s11")
    assert torch.equal(again.predict(x), inverse.predict(x))
    with pytest.raises(TunekitError, match="reads 202"):
        again.predict(x[:, :50])
    with pytest.raises(TunekitError, match="not a tunekit inverse model"):
        InverseModel.from_state_dict({"format": "something else"})
