"""DDPG and TD3 each learn the easy preset (2 screws, 11 dB spec) from scratch within a small seeded budget.

Four envs, small networks, one update per transition (TD3 reads complex S11, DDPG the PCA
features); training stops once a 20-episode test (DDPG: 50) reaches 90 %, and the final 50-episode
evaluation on other starts must reach 80 % (a random policy tunes about a third of these starts).
"""

import pytest

from tests.experiment.conftest import tiny
from tunekit.experiment import runner

FAST = {
    "observation.n_components": 20,
    "observation.num_samples": 1000,
    "env.max_steps": 50,
    "env.randomize_units": False,  # one unit, tested on it: these test the learner, not generalisation
    "eval.units": "training",
    "agent.hidden_dims": [64, 64],
    "agent.batch_size": 64,
    "agent.learning_starts": 64,
    "agent.updates_per_step": 1,
    "agent.actor_learning_rate": 1e-3,
    "agent.critic_learning_rate": 1e-3,
    "agent.tau": 0.01,
    "train.env_steps": 5000,
    "train.eval_every_episodes": 20,
    "train.eval_episodes": 20,
    "train.checkpoint_every_episodes": 1000,
    "train.stop_at_success_rate": 0.9,
    "eval.episodes": 50,
    "seed": 1,
}

# TD3 reads the quick start's complex S11 (dB, Re, Im): on easy-2 recalibrated so its screw ends are
# far out of tune, the 8 PCA features of |S11| left TD3 seed-sensitive on this budget (seed 1 66 %,
# seed 3 32 %); with the phase, seeds 1-3 all tuned 100 % and stopped after 788-2,356 env steps.
COMPLEX_S11 = {"kind": "s11-db", "complex_s11": True}

AGENTS = {
    "td3": {"agent.kind": "td3"},
    # DDPG explores with constant noise here (sigma 0.15 of the half range); the paper's annealing
    # from epsilon = 1 over 100,000 frames is far longer than this budget.
    # Its periodic test takes 50 episodes: on 20, DDPG stopped at a lucky 95 % and then scored 66 %
    # on the final 50 (easy-2 recalibrated so its screw ends are far out of tune; its basin and
    # random-start share are unchanged, the one trained unit's tuned point moved).
    "ddpg": {"agent.kind": "ddpg", "agent.explore_frames": 0, "agent.epsilon_end": 0.3, "agent.noise_sigma": 0.5,
             "train.eval_episodes": 50},
}


@pytest.mark.parametrize("kind", list(AGENTS))
def test_agent_learns_the_easy_preset(kind, tmp_path):
    changes = {**FAST, **AGENTS[kind]}
    if kind == "td3":
        changes = {k: v for k, v in changes.items() if not k.startswith("observation.")}
    recipe = tiny(observation=COMPLEX_S11 if kind == "td3" else None, **changes)
    summary = runner.run(recipe, out=tmp_path / kind).summary
    assert summary["train"]["env_steps"] <= 5000
    assert summary["eval"]["success_rate"] >= 0.8, summary
