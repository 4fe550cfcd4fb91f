"""Env steps to 95 % test success: the sample-efficient setting, where a real bench pays per move.

Runs each recipe once per seed (``tunekit run`` in-process, one worker process per job) and reads
the periodic tests in each run's ``metrics.jsonl``:

- ``to 95 %``: training env steps before the first test with >= 95 % success (``train.env_steps_to_95``);
- ``held 90 %``: training env steps before the first test from which every later test has >= 90 %
  (the first figure can be a lucky test; this one says the policy stays good);
- the final 100-episode evaluation: success rate and mean steps to tune.

Test episodes are not counted as env steps (on a bench they would cost moves as well).

Usage::

    python benchmarks/bench_sample_efficiency.py                      # DDPG and TD3 few-steps, seeds 1-3
    python benchmarks/bench_sample_efficiency.py --recipes recipes/agents/td3-few-steps.toml --seeds 1 2 3 4 5

Prints a row per run and, per recipe, the median against the target of 5,000 env steps (ratio
target / median: >= 1 meets it). Not a timed test; about 3 minutes per run on this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

TARGET_ENV_STEPS = 5000
RECIPES = ["recipes/agents/ddpg-few-steps.toml", "recipes/agents/td3-few-steps.toml"]


def one_run(recipe_path: str, seed: int, root: str) -> dict:
    import os

    os.environ["TUNEKIT_QUIET"] = "1"
    from tunekit.experiment.runner import run
    from tunekit.recipe import load_recipe

    out = Path(root) / f"{Path(recipe_path).stem}-seed{seed}"
    result = run(load_recipe(recipe_path, [f"seed={seed}"]), out=out)
    tests = [row for row in map(json.loads, (out / "metrics.jsonl").read_text().splitlines()) if row.get("type") == "test"]
    held = next((t["env_steps"] for i, t in enumerate(tests) if all(u["success_rate"] >= 0.9 for u in tests[i:])), None)
    summary = result.summary
    return {
        "recipe": recipe_path, "seed": seed,
        "to_95": summary["train"]["env_steps_to_95"], "held_90": held,
        "success": summary["eval"]["success_rate"], "mean_steps": summary["eval"]["mean_steps"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipes", nargs="+", default=RECIPES)
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--jobs", type=int, default=2, help="runs side by side (one torch thread each)")
    parser.add_argument("--out", help="keep the run folders here (default: a temporary folder)")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or tmp
        with ProcessPoolExecutor(args.jobs) as pool:
            futures = [pool.submit(one_run, r, s, root) for r in args.recipes for s in args.seeds]
            rows = [f.result() for f in futures]

    def fmt(value) -> str:
        return "never" if value is None else f"{value:,}"

    print(f"{'recipe':42s} {'seed':>4s} {'to 95 %':>9s} {'held 90 %':>10s} {'success':>8s} {'steps':>6s}")
    for row in rows:
        print(f"{row['recipe']:42s} {row['seed']:4d} {fmt(row['to_95']):>9s} {fmt(row['held_90']):>10s} "
              f"{row['success']:8.0%} {row['mean_steps']:6.1f}")
    for recipe in args.recipes:
        mine = [r["to_95"] for r in rows if r["recipe"] == recipe]
        reached = [v for v in mine if v is not None]
        if len(reached) < len(mine):
            print(f"{recipe}: {len(mine) - len(reached)} of {len(mine)} seeds never reached 95 %: target missed")
            continue
        median = statistics.median(reached)
        verdict = "met" if median <= TARGET_ENV_STEPS else "missed"
        print(f"{recipe}: median {median:,.0f} env steps to 95 %, target {TARGET_ENV_STEPS:,}: "
              f"ratio {TARGET_ENV_STEPS / median:.2f} ({verdict}); worst seed {max(reached):,}")


if __name__ == "__main__":
    main()
