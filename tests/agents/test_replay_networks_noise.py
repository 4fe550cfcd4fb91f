"""Shared agent pieces: a circular replay on the device, the MLP builder, exploration schedules."""

import pytest
import torch

from tunekit.agents.networks import mlp, soft_update
from tunekit.agents.noise import GaussianNoise, LinearSchedule, OrnsteinUhlenbeckNoise
from tunekit.agents.normalization import RunningNormalizer
from tunekit.agents.replay import ReplayBuffer, UpdateRatio, transition_fields
from tunekit.errors import TunekitError


def _buffer(capacity=5):
    return ReplayBuffer(capacity, {"x": ((2,), torch.float32), "done": ((), torch.bool)})


def test_replay_wraps_around_and_keeps_the_newest_rows():
    buffer = _buffer(5)
    buffer.add(x=torch.arange(8.0).view(4, 2), done=torch.zeros(4, dtype=torch.bool))
    buffer.add(x=-torch.ones(3, 2), done=torch.ones(3, dtype=torch.bool))
    assert (len(buffer), buffer.position) == (5, 2)
    assert buffer.storage["x"][:, 0].tolist() == [-1.0, -1.0, 4.0, 6.0, -1.0]


def test_replay_state_round_trips_with_its_write_position():
    buffer = _buffer(5)
    buffer.add(x=torch.randn(3, 2), done=torch.zeros(3, dtype=torch.bool))
    copy = _buffer(5)
    copy.load_state_dict(buffer.state_dict())
    assert (len(copy), copy.position) == (3, 3)
    assert torch.equal(copy.storage["x"], buffer.storage["x"])
    g1, g2 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    assert torch.equal(buffer.sample(4, g1)["x"], copy.sample(4, g2)["x"])


def test_replay_refuses_a_state_of_another_shape():
    buffer = ReplayBuffer(5, transition_fields(3, 2))
    other = ReplayBuffer(5, transition_fields(4, 2))
    other.add(observations=torch.zeros(1, 4), actions=torch.zeros(1, 2), rewards=torch.zeros(1),
              next_observations=torch.zeros(1, 4), terminated=torch.zeros(1))
    with pytest.raises(TunekitError, match="another filter or observation"):
        buffer.load_state_dict(other.state_dict())


def test_update_ratio_carries_fractions_over_vector_steps():
    ratio = UpdateRatio(0.25, learning_starts=4)
    assert ratio.due(2, stored=2) == 0  # before learning starts nothing is owed
    assert [ratio.due(2, stored=10) for _ in range(4)] == [0, 1, 0, 1]
    assert UpdateRatio(2.0, 1).due(3, stored=3) == 6


def test_mlp_has_the_papers_shape():
    net = mlp(20, [300, 600], 4, "relu", "tanh")
    widths = [m.out_features for m in net if isinstance(m, torch.nn.Linear)]
    assert widths == [300, 600, 4]
    assert isinstance(net[-1], torch.nn.Tanh)
    out = net(torch.randn(7, 20) * 100)
    assert out.shape == (7, 4) and out.abs().max() <= 1


def test_soft_update_moves_the_target_by_tau():
    source, target = mlp(3, [4], 2), mlp(3, [4], 2)
    before = [p.clone() for p in target.parameters()]
    soft_update(target, source, 0.1)
    for b, t, s in zip(before, target.parameters(), source.parameters()):
        assert torch.allclose(t, 0.9 * b + 0.1 * s)


def test_epsilon_anneals_linearly_from_one_over_the_frames():
    schedule = LinearSchedule(1.0, 0.0, 100_000)
    assert [schedule(f) for f in (0, 50_000, 100_000, 200_000)] == [1.0, 0.5, 0.0, 0.0]


def test_noise_processes_have_per_screw_scale_and_reset_per_env():
    g = torch.Generator().manual_seed(0)
    gauss = GaussianNoise(torch.tensor([0.0, 1.0]), 1000, 2, "cpu")
    sample = gauss.sample(g)
    assert sample[:, 0].abs().max() == 0 and 0.9 < sample[:, 1].std() < 1.1
    ou = OrnsteinUhlenbeckNoise(0.3, 3, 2, "cpu")
    ou.sample(g)
    ou.reset(torch.tensor([1]))
    assert ou.x[1].abs().sum() == 0 and ou.x[0].abs().sum() > 0


def test_running_normaliser_matches_the_batch_statistics():
    x = torch.randn(200, 3, dtype=torch.float64) * 3 + 2
    norm = RunningNormalizer(3)
    norm.update(x[:50])
    norm.update(x[50:])
    assert torch.allclose(norm.mean, x.mean(0)) and torch.allclose(norm.var, x.var(0, unbiased=False))


def test_paper_noise_is_theta_times_mu_minus_the_action_plus_sigma_white_noise():
    # yanpanlau/DDPG-Keras-Torcs OU.function(x, mu, theta, sigma) = theta * (mu - x) + sigma * randn
    from tunekit.agents.noise import PaperNoise

    noise = PaperNoise(theta=(0.6, 1.0), mu=(0.0, 0.5), sigma=(0.3, 0.1), num_envs=2, num_actions=2, device="cpu")
    actions = torch.tensor([[0.5, -1.0], [-0.25, 0.5]])
    drawn = noise.sample(torch.Generator().manual_seed(3), actions=actions)
    white = torch.randn(2, 2, generator=torch.Generator().manual_seed(3))
    by_hand = torch.tensor([
        [0.6 * (0.0 - 0.5) + 0.3 * white[0, 0], 1.0 * (0.5 + 1.0) + 0.1 * white[0, 1]],
        [0.6 * (0.0 + 0.25) + 0.3 * white[1, 0], 1.0 * (0.5 - 0.5) + 0.1 * white[1, 1]],
    ])
    assert torch.allclose(drawn, by_hand, atol=1e-6)


def test_paper_noise_keeps_no_state_and_needs_the_actions():
    from tunekit.agents.noise import PaperNoise

    noise = PaperNoise(theta=1.0, mu=0.0, sigma=0.0, num_envs=3, num_actions=2, device="cpu")
    actions = torch.full((3, 2), 0.7)
    # sigma = 0 and theta = 1: the noise exactly cancels the action, draw after draw
    for _ in range(3):
        assert torch.equal(actions + noise.sample(actions=actions), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="current actions"):
        noise.sample()


def test_output_layer_init_draws_small_weights_and_zero_bias():
    from tunekit.agents.networks import init_output_layer

    torch.manual_seed(0)
    net = mlp(20, [300, 600], 4, "relu", "tanh")
    init_output_layer(net, 1e-4)
    last = net[-2]
    assert last.weight.shape == (4, 600)
    assert 0.8e-4 < float(last.weight.detach().std()) < 1.2e-4
    assert torch.equal(last.bias, torch.zeros(4))
    assert float(net[0].weight.detach().std()) > 1e-2  # the hidden layers keep their initialisation
