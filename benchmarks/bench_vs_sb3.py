"""Wall-clock to 90 % test success: tunekit (many envs on one device) against stable-baselines3 TD3.

Both learn the same MDP: the same preset, observation (the paper's 20 PCA features) and reward
(goal + limit + 10 x direction), the same seed, on this machine, one run each. Both are tested the
same way, with tunekit's evaluation protocol on the same 100 seeded test episodes (batched, greedy
policy), and the clock includes those tests on both sides:

- tunekit: ``tunekit run`` of a recipe (``--agent``: PPO through rsl-rl on 256 envs by default),
  stopping at the first periodic test with >= 90 % success; the time is that test's ``seconds``
  in ``metrics.jsonl`` (training time since the loop started, tests included);
- stable-baselines3: ``TD3("MlpPolicy")`` with its defaults (plus Gaussian action noise 0.1) on
  tunekit's gymnasium env (``tunekit.env.gym.TuningGymEnv``), a callback running the same test
  every ``--sb3-test-every`` env steps; the time is ``model.learn``'s wall-clock up to the first
  test with >= 90 %, or the cap ``--sb3-budget-s`` (then the ratio is a lower bound).

Usage::

    python benchmarks/bench_vs_sb3.py                     # easy-2, seed 0
    python benchmarks/bench_vs_sb3.py --preset paper-4 --sb3-budget-s 1800

Prints both times and the ratio (target: tunekit >= 10x faster), and the CPU times (robust to other
load on a shared machine: tunekit's whole run against SB3's time to the target). Not a timed test.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

TARGET = 0.9
REWARDS = {
    "goal": {"kind": "goal"},
    "limit": {"kind": "limit"},
    "direction": {"kind": "direction", "weight": 10},
}
EVAL = {"episodes": 100, "seed": 12345, "num_envs": 100}

AGENTS = {
    # PPO through rsl-rl-lib's OnPolicyRunner: 256 envs x 16 steps per iteration.
    "ppo": ({"kind": "ppo", "num_steps_per_env": 16}, {"num_envs": 256}, 400),
    # tunekit's TD3, batched over 64 envs, one update per 8 transitions.
    "td3": ({"kind": "td3", "updates_per_step": 0.125, "learning_starts": 2048}, {"num_envs": 64}, 200),
}


def tunekit_time(preset: str, seed: int, agent: str, max_steps: int, budget_steps: int) -> dict:
    from tunekit.experiment.runner import run
    from tunekit.recipe import recipe_from_dict

    agent_table, env_table, test_every = AGENTS[agent]
    recipe = recipe_from_dict({
        "name": f"bench-{agent}", "seed": seed,
        "filter": {"kind": "coupling-matrix", "preset": preset},
        "observation": {"kind": "pca"},
        "reward": REWARDS,
        "env": {**env_table, "max_steps": max_steps},
        "agent": agent_table,
        "train": {"env_steps": budget_steps, "eval_every_episodes": test_every, "eval_episodes": EVAL["episodes"],
                  "checkpoint_every_episodes": 10**9, "stop_at_success_rate": TARGET, "torch_threads": 1},
        "eval": EVAL,
    })
    cpu = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        result = run(recipe, out=Path(tmp) / "run")
        cpu = time.process_time() - cpu
        rows = [json.loads(line) for line in (result.folder.path / "metrics.jsonl").open()]
    tests = [r for r in rows if r["type"] == "test"]
    hit = next((t for t in tests if t["success_rate"] >= TARGET), None)
    return {
        "agent": f"tunekit {agent} ({env_table['num_envs']} envs)",
        "seconds": hit["seconds"] if hit else None,
        "env_steps": hit["env_steps"] if hit else None,
        "tests": len(tests),
        "best_success": max((t["success_rate"] for t in tests), default=None),
        "final_success": result.summary["eval"]["success_rate"],
        # CPU time of the whole run (building, PCA fit, training, tests, final evaluation, plots):
        # an upper bound on the CPU time to the target, robust to other load on the machine.
        "cpu_seconds_run": round(cpu, 1),
    }


def sb3_time(preset: str, seed: int, max_steps: int, budget_s: float, test_every: int) -> dict:
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    from tunekit.env.gym import TuningGymEnv
    from tunekit.env.evaluation import evaluate

    env = TuningGymEnv(preset=preset, observation="pca", rewards=REWARDS, max_steps=max_steps, seed=seed)
    m = env.action_space.shape[0]
    model = TD3("MlpPolicy", env, seed=seed, verbose=0, device="cpu",
                action_noise=NormalActionNoise(np.zeros(m), 0.1 * np.ones(m)))

    def policy(observations):
        actions, _ = model.predict(observations["policy"].cpu().numpy(), deterministic=True)
        return torch.as_tensor(actions, dtype=torch.float32)

    class Test(BaseCallback):
        def __init__(self):
            super().__init__()
            self.start = time.perf_counter()
            self.cpu_start = time.process_time()
            self.tests: list[tuple[int, float, float]] = []  # env steps, seconds, success
            self.hit: tuple[int, float, float] | None = None

        def _on_step(self) -> bool:
            elapsed = time.perf_counter() - self.start
            if self.num_timesteps % test_every == 0:
                success = evaluate(env.core, policy, EVAL).success_rate
                elapsed = time.perf_counter() - self.start
                self.tests.append((self.num_timesteps, elapsed, success, time.process_time() - self.cpu_start))
                print(f"  sb3 td3: {self.num_timesteps} steps, {elapsed:.0f} s, test success {success:.2f}", flush=True)
                if success >= TARGET:
                    self.hit = self.tests[-1]
                    return False
            return elapsed < budget_s

    test = Test()
    model.learn(total_timesteps=10**9, callback=test)
    return {
        "agent": "stable-baselines3 TD3 (1 env)",
        "seconds": test.hit[1] if test.hit else None,
        "env_steps": test.hit[0] if test.hit else test.num_timesteps,
        "tests": len(test.tests),
        "best_success": max((t[2] for t in test.tests), default=None),
        "capped_at_s": None if test.hit else round(time.perf_counter() - test.start, 1),
        "cpu_seconds": round(test.hit[3], 1) if test.hit else round(time.process_time() - test.cpu_start, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="easy-2")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--agent", choices=sorted(AGENTS), default="ppo", help="tunekit's agent")
    parser.add_argument("--max-steps", type=int, default=50, help="steps per episode, both sides")
    parser.add_argument("--tunekit-budget-steps", type=int, default=5_000_000)
    parser.add_argument("--sb3-budget-s", type=float, default=900.0, help="cap on SB3's wall-clock")
    parser.add_argument("--sb3-test-every", type=int, default=1000, help="SB3 env steps between tests")
    args = parser.parse_args()
    torch.set_num_threads(1)  # both sides, same machine: one thread avoids oversubscription

    print(f"preset {args.preset}, seed {args.seed}, target {TARGET:.0%} test success on {EVAL['episodes']} episodes")
    ours = tunekit_time(args.preset, args.seed, args.agent, args.max_steps, args.tunekit_budget_steps)
    print(f"{ours['agent']}: {ours['seconds']} s, {ours['env_steps']} env steps ({ours})", flush=True)
    theirs = sb3_time(args.preset, args.seed, args.max_steps, args.sb3_budget_s, args.sb3_test_every)
    print(f"{theirs['agent']}: {theirs['seconds']} s, {theirs['env_steps']} env steps ({theirs})")
    if ours["seconds"] is None:
        print("tunekit did not reach the target within its budget; no ratio")
        return
    if theirs["seconds"] is None:
        print(f"ratio: > {theirs['capped_at_s'] / ours['seconds']:.1f}x (SB3 did not reach {TARGET:.0%} within "
              f"{theirs['capped_at_s']} s; best test {theirs['best_success']})")
    else:
        print(f"ratio: {theirs['seconds'] / ours['seconds']:.1f}x faster (tunekit {ours['seconds']:.1f} s, "
              f"SB3 {theirs['seconds']:.1f} s)")
    print(f"CPU time: SB3 {theirs['cpu_seconds']} s to the target against tunekit's whole run "
          f"{ours['cpu_seconds_run']} s: at least {theirs['cpu_seconds'] / ours['cpu_seconds_run']:.1f}x")


if __name__ == "__main__":
    main()
