"""A trained (or classical) run's policy evaluated on a bench: all effects of recipes/bench-like/ and each alone.

    python benchmarks/bench_effects.py runs/td3-...            # the run's [eval] protocol, 100 episodes
    python benchmarks/bench_effects.py runs/td3-... --episodes 200

The filter is the run's own (same preset, units and observation fit); only ``bench`` changes, so the
rows say what each bench effect alone costs a policy that never saw a bench (port phase loading and
cable delay leave |S| alone, so their row matters only to a phase-reading observation). Success is judged on the
measured sweep (``tunekit.filters.bench``). Rows: success, mean steps over the successes, mean steps
with failures counted at the step limit, and the oracle's mean steps.
"""

from __future__ import annotations

import argparse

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir")
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    built = load_trained(args.run_dir).built
    spec = built.recipe.component("filter")
    params = {name: getattr(spec.params, name) for name in type(spec.params).model_fields}
    settings = built.recipe.eval if args.episodes is None else built.recipe.eval.model_copy(update={"episodes": args.episodes})
    rows = [("none", None), ("all (bench-like)", BENCH_LIKE)]
    rows += [(name, {name: value}) for name, value in BENCH_LIKE.items() if name not in TRACE_ONLY]
    rows.append(("port phase + delay", {name: BENCH_LIKE[name] for name in TRACE_ONLY}))
    print(f"{'bench':<22} {'success':>8} {'steps':>7} {'steps_all':>9} {'oracle':>7}")
    for label, bench in rows:
        model = type(built.env.filter)(**{**params, "bench": bench})
        env = TuningEnv(model, built.env.observation, built.env.rewards, built.env.settings, seed=built.recipe.seed)
        torch.manual_seed(built.recipe.seed)
        result = evaluate(env, built.agent, settings)
        oracle = float("nan") if result.oracle_steps_mean is None else result.oracle_steps_mean
        print(f"{label:<22} {result.success_rate:>8.0%} {result.steps_mean:>7.1f} {result.steps_all_mean:>9.1f} "
              f"{oracle:>7.1f}")


if __name__ == "__main__":
    main()
