"""How training dispatches on the agent: step-driven learners, own-loop agents (``train_with``), and
tuners that do not learn."""

import types

import torch

from tests.experiment.conftest import tiny
from tunekit import hookimpl
from tunekit.agents.base import Agent
from tunekit.experiment import runner
from tunekit.runfolder import RunFolder
from tunekit.recipe import recipe_from_dict


class StillTuner(Agent):
    """Never moves a screw and never trains."""

    learns = False

    def act(self, observations, explore=False):
        return torch.zeros(observations.batch_size[0], self.env_info.num_screws)


class OwnLoop(Agent):
    """Drives the env itself, as PPO through rsl-rl does, and never checks the budget."""

    def __init__(self, device: str = "cpu"):
        self.calls = 0

    def act(self, observations, explore=False):
        return torch.zeros(observations.batch_size[0], self.env_info.num_screws)

    def train_with(self, env, loop):
        assert loop.remaining_env_steps == 480 and not loop.done
        obs = env.get_observations()
        while True:  # the counting env raises StopTraining once the budget is spent
            obs, _, _, _ = env.step(self.act(obs))
            self.calls += 1
            if self.calls % 10 == 0:
                loop.log({"own/metric": self.calls})


def _with_agent(kind):
    data = tiny().data
    data["agent"] = {"kind": kind}
    return recipe_from_dict(data)


def _register(fresh_plugins):
    module = types.SimpleNamespace(
        register_agents=hookimpl(lambda register: (register(StillTuner, "still"), register(OwnLoop, "own-loop")))
    )
    fresh_plugins.register(module, name="dispatch-test")


def test_a_tuner_that_does_not_learn_is_only_evaluated(fresh_plugins, tmp_path):
    _register(fresh_plugins)
    summary = runner.run(_with_agent("still"), out=tmp_path / "still").summary
    assert summary["train"]["env_steps"] == 0 and summary["train"]["learns"] is False
    assert summary["eval"]["episodes"] == 8
    assert not (tmp_path / "still" / "checkpoints" / "final.pt").exists()


def test_an_own_loop_agent_is_counted_logged_and_stopped_at_the_budget(fresh_plugins, tmp_path):
    _register(fresh_plugins)
    out = tmp_path / "own"
    summary = runner.run(_with_agent("own-loop"), out=out).summary
    assert summary["train"]["env_steps"] == 480  # 4 envs x 120 steps, not one step more
    records = [r["type"] for r in RunFolder(out).read_metrics()]
    assert {"episode", "test", "agent", "eval"} <= set(records)
