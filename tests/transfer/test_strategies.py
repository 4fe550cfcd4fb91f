"""Mappings between old-equivalent and new screw positions: exact on affine data, loud when they cannot be fitted."""

import math

import pytest
import torch

from tunekit.settings import TransferSettings
from tunekit.transfer.strategies import LinearMapping, MappingError, MLPMapping, NoTransfer


def affine_pairs(k=50, m=4, seed=0):
    """Placements z uniform on [-3, 3] and old = A z + b for a known, well-conditioned A."""
    g = torch.Generator().manual_seed(seed)
    A = torch.eye(m, dtype=torch.float64) * torch.tensor([0.5, 1.0, 1.5, 0.25][:m], dtype=torch.float64)
    A = A + 0.1 * torch.randn(m, m, generator=g, dtype=torch.float64)
    b = torch.randn(m, generator=g, dtype=torch.float64)
    z = 6 * torch.rand(k, m, generator=g, dtype=torch.float64) - 3
    return z, z @ A.T + b, A, b


def test_linear_mapping_recovers_a_known_affine_relation_exactly():
    z, old, A, b = affine_pairs()
    mapping = LinearMapping()
    report = mapping.fit(old, z)
    assert torch.allclose(mapping.A, A, atol=1e-10) and torch.allclose(mapping.b, b, atol=1e-10)
    assert report["residual_rmse"] < 1e-10
    assert torch.allclose(mapping.to_new(old), z, atol=1e-10)
    # a move dx at x becomes A^-1 dx, the same as the difference of mapped positions
    dx = 0.25 * torch.ones(5, 4, dtype=torch.float64)
    assert torch.allclose(mapping.move(old[:5], dx), mapping.to_new(old[:5] + dx) - mapping.to_new(old[:5]), atol=1e-10)
    assert torch.allclose(mapping.move(old[:5], dx), dx @ torch.linalg.inv(A).T, atol=1e-10)


def test_linear_mapping_round_trips_through_its_state():
    z, old, _, _ = affine_pairs()
    mapping = LinearMapping()
    mapping.fit(old, z)
    copy = LinearMapping()
    copy.load_state_dict(mapping.state_dict())
    assert torch.allclose(copy.to_new(old), z, atol=1e-10)


def test_too_few_placements_make_a_singular_problem():
    z, old, _, _ = affine_pairs(k=4)
    with pytest.raises(MappingError, match=r"4 placements cannot fix an affine map of 4 screws.*condition number inf"):
        LinearMapping().fit(old, z)


def test_placements_that_hardly_move_a_screw_are_ill_conditioned():
    z, old, _, _ = affine_pairs()
    z[:, 2] = 1.0 + 1e-9 * torch.arange(len(z), dtype=torch.float64)
    with pytest.raises(MappingError, match=r"ill-conditioned least-squares problem \(condition number [0-9.e+]+ > "
                                           r"max_condition 1e\+04\); screw 2 varies least"):
        LinearMapping().fit(old, z)


def test_old_positions_that_ignore_a_new_screw_give_a_singular_map():
    z, old, _, _ = affine_pairs()
    old[:, 1] = old[:, 0]  # two old screws follow the same combination: A has rank 3
    with pytest.raises(MappingError, match=r"singular or ill-conditioned \(condition number of A [0-9.e+]+ > max_condition"):
        LinearMapping().fit(old, z)


def test_mlp_mapping_stays_linear_on_affine_data_and_bends_on_curved_data():
    z, old, _, _ = affine_pairs(k=100)
    report = MLPMapping(epochs=200).fit(old, z)
    assert report["residual_rmse_new"] < 0.05

    g = torch.Generator().manual_seed(3)
    z = 6 * torch.rand(200, 2, generator=g, dtype=torch.float64) - 3
    old = z + 0.6 * torch.sin(z)  # monotone, far from affine
    report = MLPMapping(epochs=500, patience=500, lr=1e-2).fit(old, z)
    assert report["residual_rmse_new"] < 0.3 * report["linear_residual_rmse_new"]


def test_no_transfer_moves_as_the_old_policy_does():
    dx = torch.randn(3, 4)
    assert torch.equal(NoTransfer().move(torch.zeros(3, 4), dx), dx)
    assert not NoTransfer.needs_pairs


def test_strategy_parameters_never_shadow_the_procedure_settings(fresh_plugins):
    settings = set(TransferSettings.model_fields)
    for component in fresh_plugins.registry("transfer"):
        clash = settings & set(component.params.model_fields)
        assert not clash, f"{component.name} parameters {clash} would be taken as [transfer] settings"
    assert set(fresh_plugins.registry("transfer").names()) >= {"none", "linear", "mlp"}
    assert math.isfinite(LinearMapping().max_condition)
