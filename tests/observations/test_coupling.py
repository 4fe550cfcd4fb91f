"""``coupling-deviation``: the extraction's verdict on each entry, as features."""

import torch

from tunekit.filters import CouplingMatrixFilter
from tunekit.observations import CouplingDeviation


def test_a_detuned_resonator_shows_in_its_own_feature():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    units = model.units([0, 0])
    tuned = model.tuned_screws(units)
    screws = tuned.clone()
    screws[1, 2] += 1.0  # R3 one unit deeper on the second row
    observation = CouplingDeviation(scale=0.05)
    observation.setup(model, units, torch.Generator())
    features = observation(model.measure(screws, units), torch.zeros_like(screws))
    assert features.shape == (2, observation.dim) and observation.dim == 4 + 5 + 1
    names = observation.feature_names()
    m33 = names.index("M33")
    # tuned: only the unit's small coupling errors remain; detuned R3: its self coupling moved by ~sensitivity
    assert features[0, :4].abs().max() < 0.05
    expected = float(model.matrix(screws, units)[1, 3, 3] - model.design[3, 3]) / 0.05
    assert abs(float(features[1, m33]) - expected) < 0.05 and abs(expected) > 2
    assert features[1, :4].abs().argmax() == m33
    assert float(features[:, -1].max()) < 0.0  # log10 residual: the fits explain the sweeps
