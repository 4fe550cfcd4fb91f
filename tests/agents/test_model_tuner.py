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


def test_it_tunes_a_filter_of_another_physics_from_the_coupling_matrix_preset_alone():
    """Combline chebyshev-6 (dispersive, its own screw law): the model tuner knows only the coupling-matrix
    preset. These two units are the ones whose extraction lands in a flipped sign or a wrong basin."""
    from tunekit.filters.combline import ComblineFilter

    physics = ComblineFilter(preset="chebyshev-6")
    seeds = torch.tensor([900_002, 900_003])
    units = physics.units(seeds)
    offsets = torch.tensor([[0.5, -0.4, 0.6, -0.5, 0.3, -0.6, 0.2, -0.3, 0.4, -0.2, 0.3],
                            [-0.6, 0.5, -0.3, 0.4, -0.5, 0.6, -0.2, 0.3, -0.4, 0.2, -0.3]], dtype=torch.float64)
    starts = (units["tuned_screws"].double() + offsets).to(physics.dtype)

    class FromStarts(TuningEnv):
        def _draw_starts(self, env_ids, episodes):
            return starts[env_ids - self.first_env_id].to(self.screw_low)

    env = FromStarts(physics, S11Db(), {}, {"num_envs": 2, "max_steps": 8}, auto_reset=False, unit_seeds=seeds)
    info = env_info_of(env)
    info.filter_model = CouplingMatrixFilter(preset="chebyshev-6")
    agent = ModelTuner(restarts=0)  # as bench_foreign_physics runs it: the rational refit alone
    agent.setup(info, seed=1)
    agent.reset(torch.arange(2))
    obs = env.get_observations()
    for _ in range(8):
        with torch.no_grad():
            obs, _, _, _ = env.step(agent.act(obs))
        if bool(env.finished.all()):
            break
    stats = env.episode_stats()
    assert bool(stats["success"].all()), stats["worst_return_loss_db"]
