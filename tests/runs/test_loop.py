"""The step loop: act, step, observe the terminal observation, reset the finished envs, record."""

import torch

from tests.env.toy_filter import ToyFilter
from tunekit.contracts import AgentProtocol
from tunekit.env import TuningEnv
from tunekit.observations import S11Db
from tunekit.rewards import Goal
from tunekit.runs import step_loop


class Recorder:
    """An agent that moves every screw by a fixed step and remembers what the loop handed it."""

    learns = True

    def __init__(self):
        self.explore, self.observed, self.resets = [], [], []

    def setup(self, spec, seed):
        pass

    def act(self, observations, explore=False):
        self.explore.append(explore)
        return torch.full((observations.batch_size[0], 3), 0.5)

    def observe(self, observations, actions, rewards, next_observations, terminated, dones):
        self.observed.append((next_observations, terminated.clone(), dones.clone()))
        return {"loss/critic": torch.tensor(0.0)}

    def reset(self, env_ids):
        self.resets.append(env_ids.tolist())

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


def test_the_loop_hands_the_agent_terminal_observations_and_resets_finished_envs():
    env = TuningEnv(ToyFilter(), S11Db(), {"goal": (1.0, Goal())}, {"num_envs": 3, "max_steps": 4}, seed=5)
    agent, steps = Recorder(), []
    assert isinstance(agent, AgentProtocol)

    def record(rewards, dones, extras, losses):
        next_observations, terminated, observed_dones = agent.observed[-1]
        assert next_observations is extras["final_observation"]  # not the next episode's first observation
        assert torch.equal(terminated, extras["terminated"] & dones) and torch.equal(observed_dones, dones)
        assert set(losses) == {"loss/critic"} and rewards.shape == (3,)
        steps.append(dones.clone())

    step_loop(env, agent, lambda: len(steps) >= 9, record)
    assert len(steps) == len(agent.explore) == 9 and all(agent.explore)
    finished = [d.nonzero().squeeze(1).tolist() for d in steps if d.any()]
    assert agent.resets == finished and finished, "every env that finished is reset, and within 4 steps some do"
    assert all(len(d) == 3 for d in steps)
