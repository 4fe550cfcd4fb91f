"""A trained (or classical) run's policy evaluated on a bench: all effects of recipes/bench-like/ and each alone.

    python benchmarks/bench_effects.py runs/td3-...            # the run's [eval] protocol, 100 episodes
    python benchmarks/bench_effects.py runs/td3-... --episodes 200
    python benchmarks/bench_effects.py RUN1 RUN2 RUN3 --label "seed 1" --label "seed 2" --label "seed 3" \\
        --json benchmarks/results/bench-effects.json          # several runs, for docs/physics.md

The filter is the run's own (same preset, units and observation fit); only ``bench`` changes, so the
rows say what each bench effect alone costs a policy that never saw a bench (port phase loading and
cable delay leave |S| alone, so their row matters only to a phase-reading observation). Success is judged on the
measured sweep (``tunekit.filters.bench``). Rows: success, mean steps over the successes, mean steps
with failures counted at the step limit, and the oracle's mean steps.
"""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

import torch

from tunekit.env import TuningEnv
from tunekit.env.evaluation import evaluate
from tunekit.runs import load_trained

# The bench of recipes/bench-like/td3.toml.
BENCH_LIKE = {
    "backlash": 0.05, "hysteresis": 0.02, "positioning_error": 0.02, "drift_mhz": 0.005, "noise_db": 0.05,
    "noise_deg": 0.3, "port_phase_deg": (30.0, -45.0), "cable_delay_ns": (2.5, 3.0),
}
# |S| unchanged: one row together, which matters only to an observation that reads the phase
TRACE_ONLY = ("port_phase_deg", "cable_delay_ns")


def effects(run_dir: str, episodes: int | None) -> list[dict]:
    """One row per bench setting: success, mean steps (successes / all, failures at the limit), the oracle's."""
    built = load_trained(run_dir).built
    spec = built.recipe.component("filter")
    params = {name: getattr(spec.params, name) for name in type(spec.params).model_fields}
    settings = built.recipe.eval if episodes is None else built.recipe.eval.model_copy(update={"episodes": episodes})
    rows = [("none", None), ("all (bench-like)", BENCH_LIKE)]
    rows += [(name, {name: value}) for name, value in BENCH_LIKE.items() if name not in TRACE_ONLY]
    rows.append(("port phase + delay", {name: BENCH_LIKE[name] for name in TRACE_ONLY}))
    out = []
    for label, bench in rows:
        model = type(built.env.filter)(**{**params, "bench": bench})
        env = TuningEnv(model, built.env.observation, built.env.rewards, built.env.settings, seed=built.recipe.seed)
        torch.manual_seed(built.recipe.seed)
        result = evaluate(env, built.agent, settings)
        out.append({"bench": label, "success": result.success_rate, "steps": result.steps_mean,
                    "steps_all": result.steps_all_mean, "oracle": result.oracle_steps_mean})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", metavar="run_dir")
    parser.add_argument("--label", dest="labels", action="append", default=None, help="a name per run (repeatable)")
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None, help="write the rows here (for benchmarks/doc_tables.py)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    labels = args.labels or args.run_dirs
    if len(labels) != len(args.run_dirs):
        parser.error(f"{len(labels)} --label for {len(args.run_dirs)} run folders; give one per run or none")
    runs = []
    for label, run_dir in zip(labels, args.run_dirs):
        print(f"# {label} ({run_dir})")
        print(f"{'bench':<22} {'success':>8} {'steps':>7} {'steps_all':>9} {'oracle':>7}")
        rows = effects(run_dir, args.episodes)
        for row in rows:
            oracle = float("nan") if row["oracle"] is None else row["oracle"]
            print(f"{row['bench']:<22} {row['success']:>8.0%} {row['steps']:>7.1f} {row['steps_all']:>9.1f} {oracle:>7.1f}")
        runs.append({"label": label, "rows": rows})
    if args.json:
        command = ["python", "benchmarks/bench_effects.py", *(["RUN_DIR"] * len(args.run_dirs)),
                   *sum((["--label", label] for label in args.labels or []), []), "--json", str(args.json)]
        if args.episodes is not None:
            command += ["--episodes", str(args.episodes)]
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": shlex.join(command), "runs": runs}, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")

if __name__ == "__main__":
    main()
