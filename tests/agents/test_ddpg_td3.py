"""DDPG and TD3: per-screw bounds, bootstrapping through time-outs, checkpoints, and they learn easy-2."""

import pytest
import torch
from tensordict import TensorDict

from tunekit.agents import DDPG, TD3, EnvInfo
from tunekit.errors import TunekitError


def _spec(num_envs=2, m=3, obs_dim=5, low=None, high=None):
    low = -torch.ones(m) if low is None else low
    high = torch.ones(m) if high is None else high
    return EnvInfo(num_envs, m, obs_dim, 10, 20, 0.25, low, high, torch.device("cpu"))


def _obs(x):
    return TensorDict({"policy": x}, batch_size=[x.shape[0]])


def _feed(agent, steps, n=2, obs_dim=5, m=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    losses = {}
    for _ in range(steps):
        obs = _obs(torch.randn(n, obs_dim, generator=g))
        actions = agent.act(obs, explore=True)
        nxt = _obs(torch.randn(n, obs_dim, generator=g))
        done = torch.rand(n, generator=g) < 0.1
        losses = agent.observe(obs, actions, torch.randn(n, generator=g), nxt, done, done) or losses
    return losses


@pytest.mark.parametrize("cls", [DDPG, TD3])
def test_paper_defaults_where_the_paper_gives_them(cls):
    ddpg = DDPG()
    assert (ddpg.hidden_dims, ddpg.actor_learning_rate, ddpg.critic_learning_rate, ddpg.gamma) == ([300, 600], 1e-4, 1e-3, 0.9)
    assert (ddpg.buffer_size, ddpg.batch_size, ddpg.epsilon(0), ddpg.epsilon(100_000)) == (100_000, 32, 1.0, 0.0)
    agent = cls()
    agent.setup(_spec(), seed=0)
    assert isinstance(agent.actor[-1], torch.nn.Tanh)


@pytest.mark.parametrize("cls", [DDPG, TD3])
def test_actions_respect_per_screw_bounds(cls):
    low, high = torch.tensor([-1.0, -0.2, 0.0]), torch.tensor([1.0, 0.2, 0.5])
    agent = cls(noise_sigma=5.0)
    agent.setup(_spec(num_envs=64, low=low, high=high), seed=0)
    actions = agent.act(_obs(torch.randn(64, 5) * 10), explore=True)
    assert actions.shape == (64, 3)
    assert (actions >= low).all() and (actions <= high).all()
    assert (actions[:, 1].abs() == 0.2).any()  # noise this large clips at the narrow screw's own bound


@pytest.mark.parametrize("cls", [DDPG, TD3])
def test_an_action_space_it_cannot_drive_is_a_clear_error(cls):
    agent = cls()
    with pytest.raises(TunekitError, match="finite bounds"):
        agent.setup(_spec(low=torch.tensor([-1.0, -float("inf"), -1.0])), seed=0)
    with pytest.raises(TunekitError, match="one bound per screw"):
        agent.setup(_spec(low=-torch.ones(1), high=torch.ones(1)), seed=0)


@pytest.mark.parametrize("cls", [DDPG, TD3])
def test_updates_follow_the_update_to_data_ratio(cls):
    agent = cls(batch_size=8, learning_starts=8, updates_per_step=0.5, hidden_dims=(16,))
    agent.setup(_spec(num_envs=2), seed=0)
    _feed(agent, 10)  # 20 transitions; updates start once 8 are stored: 0.5 * 2 per vector step
    assert agent.updates == 0.5 * 2 * (10 - 3)


def test_time_outs_bootstrap_and_terminal_states_do_not():
    agent = DDPG(batch_size=2, learning_starts=10**6, hidden_dims=(8,))
    agent.setup(_spec(num_envs=2), seed=0)
    obs = _obs(torch.zeros(2, 5))
    agent.observe(obs, torch.zeros(2, 3), torch.ones(2), _obs(torch.ones(2, 5)),
                  terminated=torch.tensor([True, False]), dones=torch.tensor([True, True]))
    stored = agent.replay.storage
    assert stored["terminated"][:2].tolist() == [1.0, 0.0]
    assert torch.equal(stored["next_observations"][:2], torch.ones(2, 5))


@pytest.mark.parametrize("cls", [DDPG, TD3])
def test_checkpoint_round_trip_continues_bit_for_bit(cls):
    def make():
        agent = cls(batch_size=8, learning_starts=8, hidden_dims=(16, 16), noise="ou")
        agent.setup(_spec(), seed=1)
        return agent

    a = make()
    _feed(a, 12)
    b = make()
    b.load_state_dict(a.state_dict())
    assert b.replay.position == a.replay.position and b.frames == a.frames
    la, lb = _feed(a, 6, seed=9), _feed(b, 6, seed=9)
    assert {k: float(v) for k, v in la.items()} == {k: float(v) for k, v in lb.items()}
    probe = _obs(torch.randn(4, 5))
    assert torch.equal(a.act(probe), b.act(probe))


def test_a_checkpoint_of_another_shape_or_algorithm_is_refused():
    a = DDPG(hidden_dims=(8,))
    a.setup(_spec(obs_dim=5), seed=0)
    b = DDPG(hidden_dims=(8,))
    b.setup(_spec(obs_dim=6), seed=0)
    with pytest.raises(TunekitError, match="observation_dim = 5"):
        b.load_state_dict(a.state_dict())
    c = TD3(hidden_dims=(8,))
    c.setup(_spec(obs_dim=5), seed=0)
    with pytest.raises(TunekitError, match="saved by 'ddpg'"):
        c.load_state_dict(a.state_dict())


def test_ddpg_is_not_a_td3():
    assert not issubclass(DDPG, TD3) and not issubclass(TD3, DDPG)


def test_paper_noise_at_epsilon_one_pulls_the_action_toward_mu():
    # theta = 1, sigma = 0: at epsilon = 1 the explored action is mu, whatever the actor outputs
    agent = DDPG(noise="paper", paper_theta=1.0, paper_mu=(0.5, -0.5, 0.0), noise_sigma=0.0)
    agent.setup(_spec(num_envs=4), seed=0)
    actions = agent.act(_obs(torch.randn(4, 5)), explore=True)
    assert torch.allclose(actions, torch.tensor([0.5, -0.5, 0.0]).expand(4, 3), atol=1e-6)


def test_output_init_scale_makes_the_untrained_policy_output_about_zero():
    small, default = DDPG(output_init_scale=1e-4), DDPG()
    small.setup(_spec(num_envs=8), seed=0)
    default.setup(_spec(num_envs=8), seed=0)
    obs = _obs(torch.randn(8, 5))
    assert float(small.act(obs).abs().max()) < 1e-2
    assert float(default.act(obs).abs().max()) > 1e-2


def test_paper_noise_and_init_options_are_checked():
    with pytest.raises(TunekitError, match="output_init_scale"):
        DDPG(output_init_scale=0.0)
    with pytest.raises(TunekitError, match="noise_sigma"):
        DDPG(noise_sigma=-0.1)
    agent = DDPG(noise="paper", paper_theta=(0.6, 0.6))
    with pytest.raises(TunekitError, match="paper_theta.*one per screw \\(3\\)"):
        agent.setup(_spec(), seed=0)


def test_td3_params_inherit_the_off_policy_fields_and_change_only_their_defaults():
    from tunekit.agents.ddpg import DDPGParams
    from tunekit.agents.off_policy import OffPolicyParams
    from tunekit.agents.td3 import TD3Params

    shared, td3 = OffPolicyParams.model_fields, TD3Params.model_fields
    assert set(td3) - set(shared) == {"policy_delay", "target_noise", "target_noise_clip"}
    assert DDPGParams.model_fields.keys() == shared.keys() and DDPGParams().hidden_dims == (300, 600)
    assert td3["hidden_dims"].description == shared["hidden_dims"].description and TD3Params().hidden_dims == (256, 256)
    with pytest.raises(TunekitError, match=r"agent.tau = 0.0: Input should be greater than 0"):
        TD3(tau=0.0)
