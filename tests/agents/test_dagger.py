"""DAgger: a student that reads only the measured sweep learns the z*-aware oracle's moves."""

import pytest
import torch
from tensordict import TensorDict

from tunekit.agents import DAgger
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError
from tunekit.experiment.runner import run
from tunekit.env.build import env_info_of
from tunekit.filters import CouplingMatrixFilter
from tunekit.observations import S11Db
from tunekit.recipe import recipe_from_dict


def paper4_recipe(**changes):
    data = {
        "name": "dagger-paper-4", "seed": 0,
        "filter": {"kind": "coupling-matrix", "preset": "paper-4"},
        "observation": {"kind": "s11-db", "complex_s11": True},
        "reward": {"goal": {"kind": "goal"}},
        "env": {"num_envs": 64, "max_steps": 50},  # every episode a new unit
        "agent": {"kind": "dagger", "hidden_dims": [128, 128], "batch_size": 256, "learning_starts": 512,
                  "beta_decay_env_steps": 4000},
        "train": {"env_steps": 64 * 150, "eval_every_episodes": 100_000, "checkpoint_every_episodes": 100_000},
        "eval": {"episodes": 50, "units": "held-out"},
    }
    for key, value in changes.items():
        data[key] = {**data[key], **value}
    return recipe_from_dict(data)


def paper4_env(num_envs=8, **settings):
    model = CouplingMatrixFilter(preset="paper-4")
    return TuningEnv(model, S11Db(complex_s11=True), {}, {"num_envs": num_envs, "max_steps": 50, **settings}, seed=3)


def test_the_teacher_moves_every_screw_toward_its_tuned_position_by_at_most_one_step():
    env = paper4_env()
    tuned = env.tuned_screws()
    action = env.oracle_action()
    assert float(action.abs().max()) <= 1.0
    expected = (tuned - env.screws).clamp(-env.step_size, env.step_size)
    torch.testing.assert_close(action * env.step_size, expected)


def test_following_the_teacher_takes_exactly_the_oracle_steps():
    model = CouplingMatrixFilter(preset="paper-4")
    env = TuningEnv(model, S11Db(), {}, {"num_envs": 16, "max_steps": 50}, seed=3, auto_reset=False)
    oracle = env.oracle_steps()
    while not bool(env.finished.all()):
        env.step(env.oracle_action())
    assert bool(env.succeeded.all())
    assert torch.equal(env.episode_steps, oracle)


def test_the_student_reads_only_the_policy_features():
    env = paper4_env()
    agent = DAgger(hidden_dims=[32])
    agent.setup(env_info_of(env), seed=0)
    obs = env.get_observations()
    features_only = TensorDict({"policy": obs["policy"]}, batch_size=obs.batch_size)
    torch.testing.assert_close(agent.act(obs), agent.act(features_only))
    assert "tuned" not in " ".join(obs.keys())  # no group of the observation holds z*


def test_the_student_learns_to_tune_held_out_units_within_a_small_budget(tmp_path, fresh_plugins):
    summary = run(paper4_recipe(), out=tmp_path / "run").summary
    assert summary["eval"]["units"] == "held-out"
    assert summary["eval"]["success_rate"] >= 0.9
    assert summary["eval"]["oracle_ratio"] <= 2.0


def test_an_untrained_student_does_not_tune(tmp_path, fresh_plugins):
    summary = run(paper4_recipe(train={"env_steps": 64}), out=tmp_path / "run").summary
    assert summary["eval"]["success_rate"] <= 0.2


def test_a_checkpoint_restores_the_same_moves():
    env = paper4_env()
    spec = env_info_of(env)
    agent, other = DAgger(hidden_dims=[32]), DAgger(hidden_dims=[32])
    agent.setup(spec, seed=0)
    other.setup(spec, seed=1)
    obs = env.get_observations()
    agent.normalizer.update(obs["policy"])
    other.load_state_dict(agent.state_dict())
    torch.testing.assert_close(other.act(obs), agent.act(obs))
    with pytest.raises(TunekitError, match="saved by 'ppo'"):
        other.load_state_dict({**agent.state_dict(), "algorithm": "ppo"})


def test_an_env_that_does_not_know_the_tuned_screws_is_refused_with_the_reason():
    env = paper4_env()
    agent = DAgger(hidden_dims=[32])
    agent.setup(env_info_of(env), seed=0)

    class Bench:  # what a bench or measured data gives: no z*
        num_envs = env.num_envs

        def oracle_action(self):
            return None

    with pytest.raises(TunekitError, match="z\\*"):
        agent.train_with(Bench(), loop=None)
