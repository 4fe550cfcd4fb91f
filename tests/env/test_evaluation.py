"""The evaluation protocol: seeded, batch-invariant, the same episodes for every agent."""

import math

import pytest
import torch

from tests.env.toy_filter import ToyFilter
from tunekit.env import TuningEnv, seeding
from tunekit.env.evaluation import evaluate, evaluation_units
from tunekit.settings import HELD_OUT_LIMIT, EvalSettings
from tunekit.observations import S11Db
from tunekit.rewards import Goal


def template(**settings) -> TuningEnv:
    settings = {"num_envs": 2, "max_steps": 30, "randomize_units": False, **settings}
    return TuningEnv(ToyFilter(), S11Db(), {"goal": (1.0, Goal())}, settings, seed=99)


class StandStill:
    """An agent-like object (``act`` and ``reset``, as tunekit agents have) that counts its resets."""

    def __init__(self):
        self.resets = 0

    def reset(self, env_ids):
        self.resets += 1

    def act(self, observations, explore=False):
        return torch.zeros(observations.batch_size[0], 3)


def zero(obs):
    return torch.zeros(obs.batch_size[0], 3)


def test_zero_policy_fails_everywhere_and_steps_count_as_max_steps():
    result = evaluate(template(), zero, {"episodes": 12, "num_envs": 12, "max_steps": 5})
    starts_passing = sum(result.per_episode.success)
    assert result.episodes == 12 and result.max_steps == 5
    assert result.success_rate == pytest.approx(starts_passing / 12)
    if starts_passing == 0:
        assert math.isnan(result.steps_mean)
        assert result.steps_all_mean == 5.0 and result.steps_all_p90 == 5.0
    assert result.limit_hits_mean == 0.0 and result.invalid_actions == 0
    assert len(result.per_episode.oracle_steps) == 12


def test_results_do_not_depend_on_the_batch_size_or_the_template_seed():
    settings = {"episodes": 10, "max_steps": 8, "seed": 4}
    gen = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    runs = []
    for num_envs, env in ((10, template()), (3, template()), (4, TuningEnv(ToyFilter(), S11Db(), {}, {"num_envs": 7}, seed=1))):
        g = gen()
        policy = lambda obs, g=g: torch.zeros(obs.batch_size[0], 3)  # noqa: E731
        runs.append(evaluate(env, policy, {**settings, "num_envs": num_envs}).per_episode)
    assert runs[0].oracle_steps == runs[1].oracle_steps == runs[2].oracle_steps
    assert runs[0].final_return_loss_db == runs[1].final_return_loss_db


def test_same_seed_gives_every_agent_the_same_starts_and_another_seed_others():
    a = evaluate(template(), zero, {"episodes": 8, "max_steps": 2, "seed": 1})
    b = evaluate(template(), lambda obs: torch.ones(obs.batch_size[0], 3), {"episodes": 8, "max_steps": 2, "seed": 1})
    c = evaluate(template(), zero, {"episodes": 8, "max_steps": 2, "seed": 2})
    assert a.per_episode.oracle_steps == b.per_episode.oracle_steps
    assert a.per_episode.oracle_steps != c.per_episode.oracle_steps


def test_unit_seeds_are_cycled_over_the_episodes():
    result = evaluate(template(), zero, {"episodes": 5, "max_steps": 1, "unit_seeds": [3, 4]})
    assert result.per_episode.unit_seed == [3, 4, 3, 4, 3]


def test_a_good_policy_reports_steps_and_the_ratio_to_the_oracle():
    env = template()
    # the toy tuned screws are 0.1 * ((seed * (k + 1)) % 7 - 3): unit 0 has z* = -0.3 everywhere
    def toward_tuned(obs):
        position = holder["env"].screws
        return ((-0.3 - position) / 0.25).clamp(-1, 1)

    holder = {}
    original_spawn = env.spawn

    def spawn(**changes):
        holder["env"] = original_spawn(**changes)
        return holder["env"]

    env.spawn = spawn
    result = evaluate(env, toward_tuned, {"episodes": 20, "max_steps": 30, "units": "training"})
    assert result.success_rate == 1.0 and result.units == "training" and result.num_units == 1
    oracle = torch.tensor(result.per_episode.oracle_steps, dtype=torch.float64)
    steps = torch.tensor(result.per_episode.steps, dtype=torch.float64)
    to_zstar = torch.tensor(result.per_episode.steps_to_zstar, dtype=torch.float64)
    # a straight line to z* is the oracle's own path: it stops where the oracle stops, before z*
    assert torch.equal(steps, oracle.clamp_min(1))
    assert (oracle <= to_zstar).all() and result.oracle_steps_mean < result.steps_to_zstar_mean
    assert result.steps_over_oracle_median == pytest.approx(1.0)
    assert result.steps_mean == pytest.approx(float(steps.mean()))
    assert result.steps_all_mean == result.steps_mean


def test_an_agent_object_is_driven_through_act_and_reset():
    agent = StandStill()
    evaluate(template(), agent, {"episodes": 6, "num_envs": 3, "max_steps": 2})
    assert agent.resets == 2  # once per batch of side-by-side episodes


# -- which units ---------------------------------------------------------------------------------

def test_by_default_every_episode_runs_on_its_own_held_out_unit():
    result = evaluate(template(), zero, {"episodes": 12, "max_steps": 1, "seed": 5})
    units = result.per_episode.unit_seed
    assert result.units == "held-out" and result.num_units == len(set(units)) == 12
    assert all(0 <= u < HELD_OUT_LIMIT for u in units) and 0 not in units  # 0: the training unit
    assert units == seeding.held_out_unit_seeds(5, 12).tolist()
    other = evaluate(template(), zero, {"episodes": 12, "max_steps": 1, "seed": 6}).per_episode.unit_seed
    assert set(units).isdisjoint(other)


def test_held_out_units_never_are_units_of_randomised_training():
    env = template(randomize_units=True, num_envs=64)
    trained = set(env.unit_seeds.tolist())
    for _ in range(3):
        env.step(torch.ones(64, 3))  # move on, some envs reset and draw new units
        trained |= set(env.unit_seeds.tolist())
    assert all(u >= HELD_OUT_LIMIT for u in trained)
    held_out, label = evaluation_units(env, EvalSettings(episodes=50))
    assert label == "held-out" and trained.isdisjoint(held_out.tolist())


def test_a_held_out_draw_equal_to_the_fixed_training_unit_is_replaced():
    seeds = seeding.held_out_unit_seeds(12345, 4)
    env = template(unit_seed=int(seeds[2]))
    units, _ = evaluation_units(env, EvalSettings(episodes=4))
    assert int(seeds[2]) not in units.tolist() and units[[0, 1, 3]].tolist() == seeds[[0, 1, 3]].tolist()


def test_training_units_are_the_training_unit_or_the_first_training_draws():
    assert evaluation_units(template(unit_seed=3), EvalSettings(units="training"))[0].tolist() == [3]
    env = template(randomize_units=True, num_envs=4)
    units, label = evaluation_units(env, EvalSettings(units="training", num_units=4))
    assert label == "training" and units.tolist() == env.unit_seeds.tolist()


def test_num_units_cycles_fewer_units_over_the_episodes():
    result = evaluate(template(), zero, {"episodes": 6, "max_steps": 1, "num_units": 2})
    units = result.per_episode.unit_seed
    assert result.num_units == 2 and units[:2] == units[2:4] == units[4:]


def test_the_held_out_limit_is_one_number_in_settings_and_seeding():
    assert seeding.HELD_OUT_LIMIT == HELD_OUT_LIMIT == 1 << 30
