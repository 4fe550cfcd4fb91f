"""PPO through rsl-rl-lib: the config comes from the recipe, rsl-rl's runner trains and logs."""

import pytest
import torch

from tunekit.agents import PPO
from tunekit.agents.ppo import LOG_FOLDER, RslRlEnv
from tunekit.env.build import build_env, env_info_of
from tunekit.errors import TunekitError
from tunekit.experiment.runner import run
from tunekit.recipe import recipe_from_dict


def easy_recipe(**changes):
    data = {
        "name": "ppo-easy", "seed": 0,
        "filter": {"kind": "coupling-matrix", "preset": "easy-2"},
        "observation": {"kind": "pca"},
        "reward": {"goal": {"kind": "goal"}, "limit": {"kind": "limit"}, "direction": {"kind": "direction", "weight": 10}},
        "env": {"num_envs": 128, "max_steps": 50, "randomize_units": False},  # one unit: the learner, not generalisation
        "agent": {"kind": "ppo", "num_steps_per_env": 16},
        # Stop at the first periodic test that passes 96 % (at most 60 rsl-rl iterations; on the
        # recalibrated easy-2, whose screws detune it far at their ends, seed 0 uses all 60).
        "train": {"env_steps": 128 * 16 * 60, "eval_every_episodes": 400, "eval_episodes": 50,
                  "stop_at_success_rate": 0.96, "checkpoint_every_episodes": 100_000},
        "eval": {"episodes": 100, "units": "training"},
    }
    for key, value in changes.items():
        data[key] = {**data[key], **value}
    return recipe_from_dict(data)


def test_config_is_built_from_the_recipe_parameters():
    agent = PPO(learning_rate=3e-4, entropy_coef=0.01, clip_param=0.1, num_learning_epochs=3, num_mini_batches=2,
                actor_hidden_dims=[64, 32], critic_hidden_dims=[32], init_noise_std=0.3, num_steps_per_env=8)
    cfg = agent.rsl_rl_config()
    algorithm = cfg["algorithm"]
    assert cfg["num_steps_per_env"] == 8
    assert cfg["obs_groups"] == {"actor": ["policy"], "critic": ["policy"]}
    assert (algorithm["class_name"], algorithm["learning_rate"], algorithm["entropy_coef"], algorithm["clip_param"]) == (
        "PPO", 3e-4, 0.01, 0.1)
    assert (algorithm["num_learning_epochs"], algorithm["num_mini_batches"]) == (3, 2)
    assert cfg["actor"]["hidden_dims"] == [64, 32] and cfg["critic"]["hidden_dims"] == [32]
    assert cfg["actor"]["distribution_cfg"]["init_std"] == 0.3
    assert agent.rsl_rl_config() == cfg  # rsl-rl resolves the config in place; each call gives a fresh one


def test_a_single_env_is_refused_before_training_with_the_fix(tmp_path, fresh_plugins):
    with pytest.raises(TunekitError, match="num_envs") as caught:
        run(easy_recipe(env={"num_envs": 1}), out=tmp_path / "run")
    assert "batched" in str(caught.value)


def test_the_adapter_clips_rsl_rl_samples_to_the_screw_bounds():
    env = build_env(preset="easy-2", observation="s11-db", rewards={"goal": {"kind": "goal"}}, num_envs=4, seed=0)
    adapter = RslRlEnv(env, -torch.ones(env.num_actions), torch.ones(env.num_actions))
    before = env.screws.clone()
    obs, rewards, dones, extras = adapter.step(torch.full((4, env.num_actions), 5.0))
    assert float(extras["log"]["step/env/invalid_actions"]) == 0.0  # nothing out of range reached the env
    moved = (env.screws - before).abs()
    assert float(moved.max()) <= env.step_size + 1e-6
    assert set(extras) == {"time_outs", "log"}


def test_learns_the_easy_preset_with_rsl_rl_and_its_logs_land_in_the_run_folder(tmp_path, fresh_plugins):
    result = run(easy_recipe(), out=tmp_path / "run")
    summary = result.summary
    # 0.87 on easy-2 recalibrated so its screw ends are far out of tune (0.9 was the bar before;
    # the preset's basin and random-start share are unchanged, the trained unit's tuned point moved)
    assert summary["eval"]["success_rate"] >= 0.85
    logs = result.folder.path / LOG_FOLDER
    assert any(p.name.startswith("events.out.tfevents") for p in logs.iterdir())
    assert any(p.name.startswith("model_") for p in logs.iterdir())
    assert "Learning iteration" in (logs / "console.log").read_text()


def test_evaluation_is_deterministic_and_within_bounds():
    env = build_env(preset="easy-2", num_envs=8, seed=0)
    agent = PPO()
    agent.setup(env_info_of(env), seed=0)
    obs = env.get_observations()
    first, second = agent.act(obs), agent.act(obs)
    assert torch.equal(first, second)
    assert float(first.abs().max()) <= 1.0


def test_re_evaluating_the_run_from_its_checkpoint_gives_the_same_result(tmp_path, fresh_plugins):
    from tunekit.experiment.training import evaluate_run

    result = run(easy_recipe(train={"env_steps": 128 * 16 * 2, "stop_at_success_rate": None}, eval={"episodes": 20}),
                 out=tmp_path / "run")
    again = evaluate_run(result.folder.path)  # a single env rebuilt from checkpoints/final.pt
    assert again["checkpoint"] == "final.pt"
    assert again["eval"]["success_rate"] == result.summary["eval"]["success_rate"]
    assert again["eval"]["mean_steps_all"] == result.summary["eval"]["mean_steps_all"]


def test_an_interrupted_run_resumes_from_its_checkpoint_and_completes(tmp_path, fresh_plugins):
    # rsl-rl's rollout under way is not checkpointed, so this is a resume, not a bit-for-bit replay.
    import json

    from tunekit.events import listening
    from tunekit.experiment.runner import resume

    recipe = easy_recipe(env={"num_envs": 64}, train={"env_steps": 64 * 16 * 6, "eval_every_episodes": 100,
                                                      "eval_episodes": 10, "stop_at_success_rate": None,
                                                      "checkpoint_every_episodes": 50}, eval={"episodes": 10})
    out = tmp_path / "run"

    tests = []

    def interrupt(progress, metrics):
        tests.append(metrics)
        if len(tests) == 1:  # the test at episode 100 comes after the checkpoint of episode 50
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), listening(interrupt):
        run(recipe, out=out)
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    resumed = resume(out)
    assert json.loads((out / "run.json").read_text())["status"] == "completed"
    assert resumed.summary["train"]["env_steps"] >= 64 * 16 * 6
