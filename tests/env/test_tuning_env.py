"""The batched tuning env: the VecEnv contract, screw limits, episodes, seeding and bad actions."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from rsl_rl.env import VecEnv

from tests.env.toy_filter import ToyFilter
from tunekit.env import TuningEnv, seeding
from tunekit.errors import TunekitError
from tunekit.filters.coupling_matrix import CouplingMatrixFilter
from tunekit.observations import S11Db
from tunekit.rewards import Goal, Limit


def toy_env(model=None, **env) -> TuningEnv:
    model = model or ToyFilter()
    rewards = {"goal": (1.0, Goal()), "limit": (2.0, Limit())}
    kwargs = {k: env.pop(k) for k in ("seed", "auto_reset", "first_env_id", "unit_seeds") if k in env}
    return TuningEnv(model, S11Db(), rewards, {"num_envs": 4, **env}, **kwargs)


def oracle_action(env: TuningEnv) -> torch.Tensor:
    """What a tuner knowing z* does: straight there at full step."""
    return ((env.tuned_screws() - env.screws) / env.step_size).clamp(-1.0, 1.0)


# -- contract ------------------------------------------------------------------------------------

def test_env_implements_the_rsl_rl_vecenv_contract():
    env = toy_env(max_steps=7)
    assert isinstance(env, VecEnv)
    assert (env.num_envs, env.num_actions, env.max_episode_length) == (4, 3, 7)
    assert env.episode_length_buf.shape == (4,) and isinstance(env.cfg, dict)
    obs = env.get_observations()
    assert obs.batch_size == torch.Size([4])
    assert obs["policy"].shape == (4, 41) and obs["s11_db"].shape == (4, 41)
    assert obs["margin_db"].shape == (4,) and obs["screw_moves"].shape == (4, 3)
    assert all(v.dtype == torch.float32 for v in obs.values())
    obs, reward, done, extras = env.step(torch.zeros(4, 3))
    assert reward.shape == (4,) and done.shape == (4,) and done.dtype == torch.bool
    assert {"time_outs", "terminated", "limit_hits", "final_observation", "log", "episode", "episode_env_ids"} <= set(extras)
    assert set(extras["log"]) >= {"step/reward/goal", "step/reward/limit", "step/env/success", "step/env/limit_hits"}
    assert all(isinstance(v, torch.Tensor) and v.ndim == 0 for v in extras["log"].values())


def test_reward_is_the_weighted_sum_and_each_term_is_logged():
    env = toy_env()
    env.screws = env.screw_high.expand(4, -1).clone()  # every +move hits the limit
    _, reward, _, extras = env.step(torch.tensor([[1.0, 1.0, 0.0]] * 4))
    expected_limit = 2.0 * (-0.1 * 2 / 3)
    assert extras["log"]["step/reward/limit"].item() == pytest.approx(expected_limit)
    assert extras["log"]["step/reward/goal"].item() == pytest.approx(-0.01)
    assert reward.tolist() == pytest.approx([expected_limit - 0.01] * 4)
    assert env.episode_limit_hits.tolist() == [2] * 4


def test_one_measure_call_per_step_for_the_whole_batch():
    model = ToyFilter()
    env = toy_env(model, num_envs=64)
    before = model.measure_calls
    for _ in range(5):
        env.step(torch.zeros(64, 3))
    assert model.measure_calls - before == 5


# -- episodes ------------------------------------------------------------------------------------

def test_time_out_ends_the_episode_without_terminating_and_auto_resets():
    env = toy_env(max_steps=3)
    starts = env.start_screws.clone()
    for step in range(3):
        obs, _, done, extras = env.step(torch.zeros(4, 3))
    assert done.all() and extras["time_outs"].all() and not extras["terminated"].any()
    assert extras["episode"]["steps"].tolist() == [3] * 4
    assert extras["episode_env_ids"].tolist() == [0, 1, 2, 3]
    assert env.episode_length_buf.tolist() == [0] * 4
    assert not torch.equal(env.start_screws, starts)  # episode 1 has new starts
    assert not torch.equal(obs["s11_db"], extras["final_observation"]["s11_db"])
    assert torch.equal(obs["screw_moves"], torch.zeros(4, 3))


def test_success_terminates_with_the_goal_reward():
    env = toy_env(max_steps=50)
    rewards, finished = torch.zeros(4), torch.zeros(4, dtype=torch.bool)
    for _ in range(50):
        _, reward, done, extras = env.step(oracle_action(env))
        assert not extras["time_outs"].any()
        rewards = torch.where(done & ~finished, reward, rewards)
        finished |= done
        if finished.all():
            break
    assert finished.all()
    assert rewards.tolist() == pytest.approx([10.0] * 4)


def test_frozen_envs_without_auto_reset_ignore_actions_and_earn_nothing():
    env = toy_env(max_steps=2, auto_reset=False)
    env.step(torch.ones(4, 3))
    env.step(torch.ones(4, 3))
    screws = env.screws.clone()
    _, reward, done, _ = env.step(torch.ones(4, 3))
    assert env.finished.all() and not done.any()
    assert torch.equal(env.screws, screws) and reward.tolist() == [0.0] * 4
    assert env.episode_length_buf.tolist() == [2] * 4


@settings(max_examples=40, deadline=None)
@given(
    step_size=st.floats(0.05, 2.0),
    actions=st.lists(
        st.lists(st.one_of(st.floats(-3.0, 3.0), st.just(math.nan), st.just(math.inf), st.just(-math.inf)), min_size=6, max_size=6),
        min_size=1, max_size=15,
    ),
)
def test_screws_never_leave_their_range(step_size, actions):
    # an unreachable spec and no time-out: no reset moves the screws behind the test's back
    env = toy_env(ToyFilter(low=-0.5, high=0.7, return_loss_db=90.0), num_envs=2, step_size=step_size, max_steps=1000)
    low, high = env.screw_low, env.screw_high
    for row in actions:
        a = torch.tensor(row, dtype=torch.float32).reshape(2, 3)
        before = env.screws.clone()
        valid = torch.nan_to_num(a, nan=0.0).clamp(-1.0, 1.0)
        proposed = before + valid * step_size
        outside = (proposed < low) | (proposed > high)
        _, _, _, extras = env.step(a)
        assert ((env.screws >= low) & (env.screws <= high)).all()
        assert torch.equal(extras["limit_hits"], outside)
        assert torch.equal(env.screws[outside], before[outside])
        assert torch.allclose(env.screws[~outside], proposed[~outside])


# -- invalid actions -------------------------------------------------------------------------------

def test_invalid_actions_are_clipped_and_counted():
    env = toy_env()
    start = env.screws.clone()
    a = torch.tensor([[math.nan, 2.0, -0.5], [0.0, 0.0, 0.0], [-math.inf, 0.0, 1.0], [1.0, -1.0, 0.0]])
    env.step(a)
    assert env.episode_invalid_actions.tolist() == [2, 0, 1, 0]
    moved = (env.screws - start) / env.step_size
    hit = env.screws == start
    expected = torch.tensor([[0.0, 1.0, -0.5], [0.0, 0.0, 0.0], [-1.0, 0.0, 1.0], [1.0, -1.0, 0.0]])
    assert torch.allclose(moved[~hit], expected[~hit], atol=1e-5)


def test_invalid_actions_rejected_name_the_setting_and_the_entry():
    env = toy_env(invalid_actions="reject")
    with pytest.raises(TunekitError, match=r"env\.invalid_actions = 'reject': action of env 1, screw 2 is nan"):
        env.step(torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, math.nan], [0.0] * 3, [0.0] * 3]))
    with pytest.raises(TunekitError, match=r"actions have shape \(4, 2\); this env takes \(4, 3\)"):
        env.step(torch.zeros(4, 2))


# -- seeding and units -----------------------------------------------------------------------------

def _splitmix64(x: int) -> int:
    mask = (1 << 64) - 1
    z = (x + 0x9E3779B97F4A7C15) & mask
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
    return z ^ (z >> 31)


def test_seeding_mix_is_splitmix64():
    xs = [0, 1, 12345, 2**62 + 7, -5]
    got = seeding.mix(torch.tensor(xs, dtype=torch.int64)).tolist()
    assert [g & ((1 << 64) - 1) for g in got] == [_splitmix64(x & ((1 << 64) - 1)) for x in xs]
    u = seeding.uniform(seeding.episode_keys(0, torch.arange(2000), torch.zeros(2000, dtype=torch.int64), 1), 4, torch.float32)
    assert 0.0 <= float(u.min()) and float(u.max()) < 1.0 and abs(float(u.mean()) - 0.5) < 0.02


def test_starts_depend_only_on_seed_env_id_and_episode():
    wide = toy_env(num_envs=6, seed=9)
    narrow = toy_env(num_envs=3, seed=9, first_env_id=2)
    assert torch.equal(wide.start_screws[2:5], narrow.start_screws)
    assert not torch.equal(toy_env(num_envs=6, seed=10).start_screws, wide.start_screws)
    again, _ = wide.reset(seed=9)
    assert torch.equal(wide.start_screws[2:5], narrow.start_screws)


def test_randomized_units_change_per_episode_and_repeat_per_seed():
    env = toy_env(randomize_units=True, max_steps=1, seed=3)
    first = env.unit_seeds.clone()
    env.step(torch.zeros(4, 3))
    assert not torch.equal(env.unit_seeds, first)
    assert torch.equal(toy_env(randomize_units=True, max_steps=1, seed=3).unit_seeds, first)
    assert torch.equal(env.units["seed"], env.unit_seeds)


def test_fixed_unit_seeds_per_env():
    env = toy_env(unit_seeds=[5, 6, 7, 8])
    assert env.units["seed"].tolist() == [5, 6, 7, 8]
    with pytest.raises(TunekitError, match="cannot be combined with env.randomize_units"):
        toy_env(unit_seeds=[5, 6, 7, 8], randomize_units=True)


def test_device_other_than_the_filter_models_is_a_clear_error():
    with pytest.raises(TunekitError, match="differs from the filter model's device"):
        TuningEnv(ToyFilter(), S11Db(), {}, {"num_envs": 1}, device="meta")


# -- the oracle on the coupling-matrix model --------------------------------------------------------

def test_steps_to_zstar_is_the_full_step_count_to_the_tuned_screws():
    model = CouplingMatrixFilter(preset="paper-4")
    env = TuningEnv(model, S11Db(), {"goal": (1.0, Goal())}, {"num_envs": 16, "max_steps": 200}, seed=1, auto_reset=False)
    to_zstar = env.steps_to_zstar()
    assert to_zstar.shape == (16,) and (to_zstar >= 1).all()
    tuned = env.tuned_screws()
    for step in range(int(to_zstar.max())):
        env.step(oracle_action(env))
        arrived = (env.screws - tuned).abs().amax(dim=1) < 1e-5
        assert torch.equal(arrived | env.finished, (to_zstar <= step + 1) | env.finished)
    assert env.finished.all() and env.succeeded.all()  # the tuned unit meets the spec
    assert (env.episode_length_buf <= to_zstar).all()


def test_oracle_steps_are_the_straight_line_tuner_stopping_at_the_first_passing_state():
    model = CouplingMatrixFilter(preset="paper-4")
    env = TuningEnv(model, S11Db(), {"goal": (1.0, Goal())}, {"num_envs": 64, "max_steps": 200}, seed=2, auto_reset=False)
    oracle, to_zstar = env.oracle_steps(), env.steps_to_zstar()
    while not bool(env.finished.all()):
        env.step(oracle_action(env))
    # the env ends an episode at the first passing state, so the same moves take exactly the oracle's steps
    assert torch.equal(env.episode_steps, oracle.clamp_min(1))
    assert (oracle <= to_zstar).all()
    assert float(oracle.double().mean()) < float(to_zstar.double().mean())  # the spec holds before z*


def test_oracle_steps_are_none_for_a_model_without_tuned_screws():
    class Unknown(ToyFilter):
        def tuned_screws(self, units):
            return None

    assert toy_env(Unknown()).oracle_steps() is None and toy_env(Unknown()).steps_to_zstar() is None


# -- rsl-rl ------------------------------------------------------------------------------------------

def test_rsl_rl_on_policy_runner_trains_on_the_env(tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    env = toy_env(num_envs=8, max_steps=6)
    cfg = {
        "num_steps_per_env": 8,
        "save_interval": 100,
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 2},
        "actor": {"class_name": "MLPModel", "hidden_dims": [8], "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5}},
        "critic": {"class_name": "MLPModel", "hidden_dims": [8]},
    }
    runner = OnPolicyRunner(env, cfg, log_dir=str(tmp_path), device="cpu")
    runner.learn(2, init_at_random_ep_len=True)
    assert runner.current_learning_iteration == 1


def test_state_dict_resumes_bit_for_bit(tmp_path):
    env = toy_env(max_steps=5, randomize_units=True)
    g = torch.Generator().manual_seed(0)
    for _ in range(7):
        env.step(torch.rand(4, 3, generator=g) * 2 - 1)
    torch.save(env.state_dict(), tmp_path / "env.pt")
    resumed = toy_env(max_steps=5, randomize_units=True)
    resumed.load_state_dict(torch.load(tmp_path / "env.pt"))
    for _ in range(6):
        a = torch.rand(4, 3, generator=g) * 2 - 1
        o1, r1, d1, _ = env.step(a)
        o2, r2, d2, _ = resumed.step(a)
        assert torch.equal(o1["policy"], o2["policy"]) and torch.equal(r1, r2) and torch.equal(d1, d2)


def test_episode_steps_count_moves_even_when_rsl_rl_offsets_the_length_buffer():
    env = toy_env(max_steps=10)
    env.episode_length_buf = torch.tensor([0, 4, 8, 9])  # what init_at_random_ep_len does
    _, _, done, extras = env.step(torch.zeros(4, 3))
    assert extras["episode_env_ids"].tolist() == [3] and extras["episode"]["steps"].tolist() == [1]
