"""Small, fast recipes for the tuning tests: coordinate search on easy-2 (no training)."""

SEARCH = """# tunekit tune {path}
name = "cs-study"
seed = 1
[filter]
kind = "coupling-matrix"
preset = "easy-2"
[observation]
kind = "s11-db"
[reward.goal]
kind = "goal"
[env]
num_envs = 10
max_steps = 40
[agent]
kind = "coordinate-search"
[eval]
episodes = 10
num_envs = 10
[tune]
trials = {trials}
sampler = "random"
heartbeat_s = 1
grace_s = 3
[[tune.objectives]]
metric = "{metric}"
direction = "maximize"
[tune.space]
"agent.initial_move" = {{ low = 0.25, high = 1.0 }}
"env.max_steps" = {{ choices = [40, {bad_max_steps}] }}
"""

LEARNING = """# tunekit tune {path}
name = "td3-study"
seed = 1
[filter]
kind = "coupling-matrix"
preset = "easy-2"
[observation]
kind = "s11-db"
[reward.goal]
kind = "goal"
[env]
num_envs = 8
max_steps = 40
[agent]
kind = "td3"
[train]
env_steps = {env_steps}
eval_every_episodes = 8
eval_episodes = 8
[eval]
episodes = 8
num_envs = 8
[tune]
trials = {trials}
sampler = "random"
heartbeat_s = 1
grace_s = 3
[[tune.objectives]]
metric = "eval.success_rate"
direction = "maximize"
[tune.space]
"agent.actor_learning_rate" = {{ low = 1e-4, high = 1e-3, log = true }}
"""


def search(path, trials=4, metric="eval.success_rate", bad_max_steps=40):
    return SEARCH.format(path=path, trials=trials, metric=metric, bad_max_steps=bad_max_steps)


def learning(path, trials=2, env_steps=400):
    return LEARNING.format(path=path, trials=trials, env_steps=env_steps)
