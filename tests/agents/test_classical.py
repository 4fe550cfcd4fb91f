"""Classical tuners: they only read the measured curve, pay one env step per measurement, and
solve the easy preset without training."""

import math

import pytest
import torch
from tensordict import TensorDict

from tunekit.agents import CoordinateSearch, RandomSearch
from tunekit.agents.base import EnvInfo
from tunekit.env.build import build_env
from tunekit.env.build import env_info_of
from tunekit.env.evaluation import evaluate

STEP = 0.25


def easy_env(num_envs=50):
    return build_env(preset="easy-2", observation="s11-db", rewards={"goal": {"kind": "goal"}},
                     num_envs=num_envs, max_steps=100, seed=0)


@pytest.mark.parametrize(("agent", "at_least"), [(CoordinateSearch(), 1.0), (RandomSearch(), 0.9)],
                         ids=["coordinate-search", "random-search"])
def test_solves_the_easy_preset_through_the_evaluation_protocol(agent, at_least):
    env = easy_env()
    agent.setup(env_info_of(env), seed=0)
    result = evaluate(env, agent, {"episodes": 50, "num_envs": 50})
    assert result.success_rate >= at_least
    assert result.steps_mean < 60


def test_coordinate_search_is_within_a_few_times_the_oracle_on_the_easy_preset():
    env = easy_env()
    agent = CoordinateSearch()
    agent.setup(env_info_of(env), seed=0)
    result = evaluate(env, agent, {"episodes": 50, "num_envs": 50})
    # 2.2x the oracle that stops at the first passing state (1.6x the old steps-to-z* count)
    assert result.steps_over_oracle_mean < 3.0


# -- the search itself, on a toy bench where the objective is known ----------------------------------


class Bowl:
    """A bench without physics: the margin is ``-|z - z*|^2`` (dB) and the curve is the offset."""

    def __init__(self, target, start):
        self.target, self.z = target, start.clone()
        self.moves = 0

    def measure(self):
        offset = self.z - self.target
        return TensorDict({"margin_db": -(offset**2).sum(dim=1), "s11_db": offset}, batch_size=[self.z.shape[0]])

    def step(self, actions):
        assert actions.abs().max() <= 1.0 + 1e-6, "an action left [-1, 1]"
        self.z = self.z + STEP * actions
        self.moves += 1
        return self.measure()


def spec(n, m):
    return EnvInfo(num_envs=n, num_screws=m, observation_dim=m, num_points=m, max_steps=500, step_size=STEP,
                   action_low=-torch.ones(m), action_high=torch.ones(m), device=torch.device("cpu"))


def test_coordinate_search_converges_on_a_bowl_from_far_away():
    n, m = 16, 3
    g = torch.Generator().manual_seed(1)
    target = torch.rand(n, m, generator=g) * 4 - 2
    bench = Bowl(target, torch.rand(n, m, generator=g) * 6 - 3)
    agent = CoordinateSearch(objective="worst")
    agent.setup(spec(n, m), seed=0)
    obs = bench.measure()
    for _ in range(150):
        obs = bench.step(agent.act(obs))
    # The point it trusts is at the bottom (the current measurement may be a probe beside it).
    assert float(agent._best.min()) > -1e-3


def test_a_failed_probe_is_undone_so_the_search_never_drifts_from_its_best_point():
    # Every move makes things worse: the tuner must keep returning to where it started.
    n, m = 4, 2
    start = torch.zeros(n, m)
    bench = Bowl(start.clone(), start)
    agent = CoordinateSearch(objective="worst")
    agent.setup(spec(n, m), seed=0)
    obs = bench.measure()
    for _ in range(40):
        obs = bench.step(agent.act(obs))
        assert (bench.z - start).abs().max() <= STEP * 1.0 + 1e-6  # at most one probe away
    assert float(obs["margin_db"].min()) > -(STEP**2) - 1e-6


def test_random_search_keeps_the_best_point_it_measured():
    n, m = 8, 2
    target = torch.zeros(n, m)
    bench = Bowl(target, torch.full((n, m), 2.0))
    agent = RandomSearch(objective="worst", radius=0.5)
    agent.setup(spec(n, m), seed=3)
    obs = bench.measure()
    start = obs["margin_db"].clone()
    best = torch.full((n,), -math.inf)
    for _ in range(60):
        obs = bench.step(agent.act(obs))
        assert (agent._best >= best).all(), "the best point measured got worse"
        best = agent._best.clone()
    assert (best > start).all()  # it moved downhill from |z - z*|^2 = 8


def test_a_move_the_env_refused_is_not_undone():
    # A screw at its limit does not move, so the curve stays exactly as it was.
    n, m = 1, 1
    agent = CoordinateSearch(objective="worst")
    agent.setup(spec(n, m), seed=0)
    same = TensorDict({"margin_db": torch.tensor([-1.0]), "s11_db": torch.tensor([[0.5]])}, batch_size=[1])
    first = agent.act(same)  # probe +1
    second = agent.act(same)  # refused: no undo, so only the new probe (-1), not -2 in two steps
    assert float(first) == 1.0 and float(second) == -1.0
    assert float(agent._pending.abs().max()) == 0.0


def test_state_follows_the_batch_it_is_given():
    # Evaluation batches differently from training: a tuner set up for 8 envs tunes 3 as well.
    agent = CoordinateSearch()
    env = easy_env(num_envs=8)
    agent.setup(env_info_of(env), seed=0)
    small = easy_env(num_envs=3)
    actions = agent.act(small.get_observations())
    assert actions.shape == (3, small.num_actions)


def test_classical_tuners_do_not_learn_and_say_so():
    assert CoordinateSearch.learns is False and RandomSearch.learns is False


def test_random_walk_moves_every_screw_within_bounds():
    agent = RandomSearch(mode="walk")
    env = easy_env(num_envs=5)
    agent.setup(env_info_of(env), seed=0)
    a = agent.act(env.get_observations())
    assert a.shape == (5, env.num_actions) and float(a.abs().max()) <= 1.0 and not math.isclose(float(a.abs().sum()), 0.0)
