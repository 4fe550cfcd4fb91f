"""Gymnasium faces: both env checkers pass, and single, vector and batched envs agree step by step."""

import gymnasium
import numpy as np
import pytest
import torch

import tunekit.env  # noqa: F401  (registers the ids)
from tunekit.env import TuningEnv, TuningGymEnv, TuningVectorEnv
from tunekit.filters.coupling_matrix import CouplingMatrixFilter
from tunekit.observations import PCA
from tunekit.rewards import Direction, Goal, Limit

SMALL = {"preset": "easy-2", "observation_params": {"n_components": 6, "num_samples": 200}}


@pytest.fixture(scope="module")
def parts():
    """One filter model, a fitted observation and the paper's rewards, shared by the envs compared."""
    model = CouplingMatrixFilter(preset="easy-2")
    obs = PCA(n_components=6, num_samples=200)
    rewards = {"goal": (1.0, Goal()), "limit": (1.0, Limit()), "direction": (10.0, Direction())}
    TuningEnv(model, obs, rewards, {"num_envs": 1}, seed=5)  # fits the basis once
    return model, obs, rewards


def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    env = TuningGymEnv(**SMALL)
    check_env(env, skip_render_check=True)


def test_stable_baselines3_env_checker_passes():
    from stable_baselines3.common.env_checker import check_env

    check_env(TuningGymEnv(**SMALL), warn=False)


def test_registered_ids_make_single_and_vector_envs():
    env = gymnasium.make("tunekit/CouplingMatrix-v0", **SMALL)
    obs, info = env.reset(seed=1)
    assert obs.shape == (6,) and obs.dtype == np.float32 and "s11_db" in info
    vec = gymnasium.make_vec("tunekit/CouplingMatrix-v0", num_envs=3, vectorization_mode="vector_entry_point", **SMALL)
    obs, _ = vec.reset(seed=1)
    assert obs.shape == (3, 6)
    obs, reward, terminated, truncated, _ = vec.step(vec.action_space.sample())
    assert reward.shape == terminated.shape == truncated.shape == (3,)


def test_one_id_per_preset_with_the_episode_limit():
    from tunekit.settings import EnvSettings
    from tunekit.filters.presets import PRESETS

    for preset in PRESETS:
        spec = gymnasium.spec(f"tunekit/CouplingMatrix-{preset}-v0")
        assert spec.kwargs["preset"] == preset and spec.max_episode_steps == EnvSettings().max_steps
    env = gymnasium.make("tunekit/CouplingMatrix-easy-2-v0", observation_params=SMALL["observation_params"])
    assert env.unwrapped.core.filter.num_screws == env.action_space.shape[0] == 2


def test_a_misspelt_keyword_is_named_with_a_suggestion():
    from tunekit.errors import TunekitError

    with pytest.raises(TunekitError, match="unknown keyword argument 'stepsize'; did you mean 'step_size'"):
        gymnasium.make("tunekit/CouplingMatrix-easy-2-v0", stepsize=0.5)
    with pytest.raises(TunekitError, match="step_size = -1.*greater than 0"):
        gymnasium.make("tunekit/CouplingMatrix-easy-2-v0", step_size=-1)


def test_num_envs_in_make_is_one_or_names_make_vec():
    from tunekit.errors import TunekitError

    env = gymnasium.make("tunekit/CouplingMatrix-easy-2-v0", num_envs=1, **SMALL)
    assert env.reset(seed=0)[0].shape == (6,)
    with pytest.raises(TunekitError, match=r"gym.make_vec\(id, num_envs=4"):
        gymnasium.make("tunekit/CouplingMatrix-easy-2-v0", num_envs=4)


def test_make_vec_uses_the_ids_episode_limit():
    vec = gymnasium.make_vec("tunekit/CouplingMatrix-easy-2-v0", num_envs=2, vectorization_mode="vector_entry_point",
                             max_episode_steps=7, **SMALL)
    assert vec.core.max_episode_length == 7


def test_batched_and_single_envs_agree_step_by_step(parts):
    """Env i of a batch and a single env with first_env_id = i: same starts, observations, rewards,
    ends, also across episodes (the batch auto-resets, the single env is reset by its user)."""
    model, obs, rewards = parts
    n, settings = 3, {"max_steps": 4}
    batched = TuningEnv(model, obs, rewards, {"num_envs": n, **settings}, seed=11)
    singles = [
        TuningGymEnv(TuningEnv(model, obs, rewards, {"num_envs": 1, **settings}, seed=11, first_env_id=i, auto_reset=False))
        for i in range(n)
    ]
    first = [env.reset()[0] for env in singles]
    assert np.allclose(np.stack(first), batched.get_observations()["policy"].numpy(), atol=1e-5)
    rng = np.random.default_rng(0)
    for _ in range(10):
        actions = rng.uniform(-1.2, 1.2, size=(n, model.num_screws)).astype(np.float32)
        b_obs, b_reward, _, extras = batched.step(torch.as_tensor(actions))
        for i, env in enumerate(singles):
            s_obs, s_reward, terminated, truncated, _ = env.step(actions[i])
            assert terminated == bool(extras["terminated"][i]) and truncated == bool(extras["time_outs"][i])
            assert s_reward == pytest.approx(float(b_reward[i]), abs=1e-4)
            assert np.allclose(s_obs, extras["final_observation"]["policy"][i].numpy(), atol=1e-4)
            if terminated or truncated:
                s_obs, _ = env.reset()
            assert np.allclose(s_obs, b_obs["policy"][i].numpy(), atol=1e-4)


def test_vector_env_is_the_batched_env_with_final_observations_in_infos(parts):
    model, obs, rewards = parts
    settings = {"num_envs": 4, "max_steps": 3}
    core = TuningEnv(model, obs, rewards, settings, seed=2)
    vec = TuningVectorEnv(env=TuningEnv(model, obs, rewards, settings, seed=2))
    v_obs, _ = vec.reset()
    # 4 units step their physics on the small-batch (numpy) path, the core on torch's: equal to float tolerance
    close = {"rtol": 1e-4, "atol": 1e-4}
    assert np.allclose(v_obs, core.get_observations()["policy"].numpy(), **close)
    actions = np.full((4, model.num_screws), 0.5, np.float32)
    for step in range(3):
        v_obs, v_reward, v_term, v_trunc, infos = vec.step(actions)
        c_obs, c_reward, _, extras = core.step(torch.as_tensor(actions))
        assert np.allclose(v_obs, c_obs["policy"].numpy(), **close) and np.allclose(v_reward, c_reward.numpy(), **close)
    assert v_trunc.all() and infos["_final_obs"].all()
    final = np.stack(list(infos["final_obs"]))
    assert np.allclose(final, extras["final_observation"]["policy"].numpy(), **close)
    assert infos["final_info"]["steps"].tolist() == [3] * 4


def test_a_single_env_steps_like_the_batched_physics_path(monkeypatch):
    # gym.make's one env takes the small-batch response path; with it switched off (every state on
    # the torch blocks of a 1,024-env batch) the episode is the same to float tolerance
    from tunekit.filters import response as module

    def episode():
        env = gymnasium.make("tunekit/CouplingMatrix-paper-4-v0")
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(0)
        seen = [obs]
        for _ in range(12):
            obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            seen += [obs, np.array([reward]), info["s11_db"]]
        return seen

    small = episode()
    monkeypatch.setattr(module, "SMALL_BATCH_STATES", 0)
    batched = episode()
    for a, b in zip(small, batched, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
