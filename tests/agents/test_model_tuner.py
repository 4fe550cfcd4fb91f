"""The model tuner: measure, extract, turn the screws the screw model says, within the evaluation protocol."""

import pytest
import torch

from tunekit.agents.model_tuner import ModelTuner
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError
from tunekit.env.build import env_info_of
from tunekit.env.evaluation import evaluate
from tunekit.filters import CouplingMatrixFilter
from tunekit.observations import S11Db


@pytest.mark.parametrize("preset, coupling_screws", [("paper-4", False), ("folded-4-2", True)])
def test_it_tunes_every_start_in_about_the_oracle_steps(preset, coupling_screws):
    model = CouplingMatrixFilter(preset=preset, coupling_screws=coupling_screws)
    env = TuningEnv(model, S11Db(), {}, {"num_envs": 6, "max_steps": 40})
    agent = ModelTuner()
    agent.setup(env_info_of(env), seed=0)
    result = evaluate(env, agent, {"episodes": 6, "num_envs": 6, "unit_seeds": [11, 12, 13]})
    assert result.success_rate == 1.0
    assert result.steps_mean <= 1.5 * result.oracle_steps_mean


def test_it_needs_a_coupling_matrix_model():
    from tests.env.toy_filter import ToyFilter

    model = ToyFilter()
    env = TuningEnv(model, S11Db(), {}, {"num_envs": 2})
    with pytest.raises(TunekitError, match="coupling-matrix"):
        ModelTuner().setup(env_info_of(env), seed=0)
