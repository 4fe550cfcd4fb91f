"""The transferring phase: the old policy's move, mapped, is exactly the old move on an affine unit."""

import torch
from tensordict import TensorDict

from tunekit.filters import CouplingMatrixFilter
from tunekit.transfer.policy import TransferObservation, TransferredPolicy
from tunekit.transfer.strategies import LinearMapping, NoTransfer
from tunekit.transfer.targets import TargetFilter


class FixedAgent:
    """Always proposes the same actions."""

    def __init__(self, actions):
        self.actions = actions

    def act(self, observations, explore=False):
        return self.actions.expand(observations.batch_size[0], -1)

    def reset(self, env_ids):
        pass


class OracleInverse:
    """Knows the old-equivalent position from the 'curve', which here carries the screws themselves."""

    inputs, input_dim = "s11", 2

    def __init__(self, target):
        self.target = target

    def predict(self, x):
        return self.target.to_base(x.double()).float()


def test_the_mapped_move_is_the_old_move_on_the_papers_scaled_unit():
    base = CouplingMatrixFilter(preset="easy-2", dtype="float64")
    target = TargetFilter(base, factors=[0.5, 1.5], shift=[0.3, -0.2])
    g = torch.Generator().manual_seed(0)
    z = (target.screw_low + (target.screw_high - target.screw_low) * torch.rand(60, 2, generator=g, dtype=torch.float64))
    mapping = LinearMapping()
    mapping.fit(target.to_base(z), z)

    a = torch.tensor([[0.8, -0.4]])
    inverse = OracleInverse(target)
    observation = TransferObservation(source=None, inverse=inverse)
    observation.source_dim = 0
    policy = TransferredPolicy(FixedAgent(a), mapping, observation, step_size=0.25, old_low=base.screw_low.float(),
                               old_high=base.screw_high.float(), move_scale=2.0)
    now = z[:5] * 0.5  # away from the edges, so no old screw is held at its limit
    actions = policy.act(TensorDict({"policy": now.float()}, batch_size=[5]))
    moved = now + actions.double() * 2.0
    assert torch.allclose(target.to_base(moved) - target.to_base(now), (a * 0.25).double().expand(5, -1), atol=1e-5)


def test_without_a_mapping_the_old_move_runs_unchanged():
    a = torch.tensor([[0.5, -1.0]])
    observation = TransferObservation(source=None, inverse=None)
    observation.source_dim = 3
    policy = TransferredPolicy(FixedAgent(a), NoTransfer(), observation, step_size=0.25,
                               old_low=-3 * torch.ones(2), old_high=3 * torch.ones(2), move_scale=0.5)
    actions = policy.act(TensorDict({"policy": torch.zeros(4, 3)}, batch_size=[4]))
    assert torch.allclose(actions * 0.5, (a * 0.25).expand(4, -1))


def test_an_old_screw_that_would_leave_its_range_is_held():
    base = CouplingMatrixFilter(preset="easy-2")
    target = TargetFilter(base)
    a = torch.tensor([[1.0, 1.0]])
    observation = TransferObservation(source=None, inverse=OracleInverse(target))
    observation.source_dim = 0
    mapping = LinearMapping()
    z = torch.rand(20, 2, generator=torch.Generator().manual_seed(1)) * 6 - 3
    mapping.fit(z, z)
    policy = TransferredPolicy(FixedAgent(a), mapping, observation, step_size=0.25, old_low=base.screw_low,
                               old_high=base.screw_high, move_scale=1.0)
    actions = policy.act(TensorDict({"policy": torch.tensor([[2.9, 0.0]])}, batch_size=[1]))
    assert actions[0, 0].abs() < 1e-5 and abs(float(actions[0, 1]) - 0.25) < 1e-5


def test_a_screw_beyond_the_old_range_may_come_back_in():
    """A new unit can map beyond the old range; a move back towards it must not be held."""
    base = CouplingMatrixFilter(preset="easy-2")
    target = TargetFilter(base)
    observation = TransferObservation(source=None, inverse=OracleInverse(target))
    observation.source_dim = 0
    mapping = LinearMapping()
    z = torch.rand(20, 2, generator=torch.Generator().manual_seed(1)) * 6 - 3
    mapping.fit(z, z)
    policy = TransferredPolicy(FixedAgent(torch.tensor([[1.0, -1.0]])), mapping, observation, step_size=0.25,
                               old_low=base.screw_low, old_high=base.screw_high, move_scale=1.0)
    actions = policy.act(TensorDict({"policy": torch.tensor([[-4.0, -4.0]])}, batch_size=[1]))
    assert abs(float(actions[0, 0]) - 0.25) < 1e-5  # back towards the range: moves
    assert actions[0, 1].abs() < 1e-5  # further out: held
