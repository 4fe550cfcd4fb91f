"""Tuning every unit of the designs that are built: the scale recipes, 3 seeds, held-out units.

Trains each ``recipes/scale/<preset>.toml`` (the DAgger student; ``--learner ppo``: ``<preset>-ppo.toml``) once per
seed (``tunekit run`` in-process) and, in the same run, evaluates the classical yardstick (``coordinate-search``) and, when its kind is
registered, the diagnosis-based ``model-tuner`` with the recipe's own ``[eval]`` table: the same
held-out units (drawn from a stream training never uses) and the same starts for every agent.

Per preset and agent it prints: success on the held-out units (mean over seeds, min-max), mean
and p90 steps of the tuned episodes, mean steps over all episodes (a failure counted at the step
limit), mean steps over the oracle's (the z*-aware straight-line tuner that stops at the first
passing state, on the same episodes), and for the learner the training env steps and wall seconds
to the first periodic test (itself on held-out units) with >= 95 % success.

A preset that is not registered in this tunekit (``cavity-12`` comes with the simulator work) is
skipped with a note, and so is any recipe that does not validate here.

Usage::

    python benchmarks/bench_scale.py                                  # every preset, seeds 1-3
    python benchmarks/bench_scale.py --presets chebyshev-6 folded-6-2 --seeds 1
    python benchmarks/bench_scale.py --quick                          # 300k env steps, 40 test episodes
    python benchmarks/bench_scale.py --device cuda --out runs/bench-scale
    python benchmarks/bench_scale.py --presets chebyshev-6 --seeds 1 --env-steps 4096 --episodes 10  # smoke run
    python benchmarks/bench_scale.py --agents coordinate-search                # the yardstick alone
    python benchmarks/bench_scale.py --learner ppo                    # the PPO recipes (<preset>.toml)

Not a timed test: up to 30 minutes per run on a 2-core CPU (``--quick``: about 2-4 minutes per run).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRESETS = ["chebyshev-6", "folded-6-2", "chebyshev-8", "cavity-12"]
QUICK = ["train.env_steps=300000", "eval.episodes=40", "train.eval_episodes=40"]
YARDSTICKS = {
    "coordinate-search": {"kind": "coordinate-search"},
    "model-tuner": {"kind": "model-tuner"},
}
YARDSTICK_MAX_STEPS = 200  # classical tuners get twice a learner's 100 moves, as in recipes/agents/


def recipe_path(preset: str, learner: str = "dagger") -> Path:
    """``recipes/scale/<preset>.toml`` (the DAgger student) or ``recipes/scale/<preset>-<learner>.toml`` (e.g. ppo)."""
    suffix = "" if learner == "dagger" else f"-{learner}"
    return ROOT / "recipes" / "scale" / f"{preset}{suffix}.toml"


def skip_reason(preset: str, learner: str = "dagger") -> str | None:
    """Why ``preset`` cannot be benchmarked here, or None."""
    from tunekit.errors import TunekitError
    from tunekit.filters.presets import PRESETS as REGISTERED
    from tunekit.recipe import load_recipe

    path = recipe_path(preset, learner)
    if not path.exists():
        return f"no recipe {path.relative_to(ROOT)}"
    if preset not in REGISTERED:
        return f"preset {preset!r} is not registered in this tunekit (registered: {', '.join(REGISTERED)})"
    try:
        load_recipe(path)
    except TunekitError as exc:
        return f"{path.relative_to(ROOT)} does not validate here: {exc}"
    return None


def summary_row(preset: str, agent: str, seed: int | None, summary: dict) -> dict:
    ev, tr = summary["eval"], summary.get("train", {})
    return {
        "preset": preset, "agent": agent, "seed": seed, "units": ev.get("units"), "num_units": ev.get("num_units"),
        "success": ev["success_rate"], "mean_steps": ev["mean_steps"], "p90_steps": ev.get("p90_steps"),
        "mean_steps_all": ev["mean_steps_all"], "oracle_ratio": ev.get("oracle_ratio"),
        "oracle_steps": ev.get("oracle_steps_mean"),
        "env_steps": tr.get("env_steps") if tr.get("learns") else None,
        "env_steps_to_95": tr.get("env_steps_to_95"), "seconds_to_95": tr.get("seconds_to_95"),
        "seconds": tr.get("seconds"),
    }


def train_learner(preset: str, seed: int, overrides: list[str], root: Path, device: str, learner: str = "dagger") -> dict:
    from tunekit.experiment.runner import run
    from tunekit.recipe import load_recipe

    recipe = load_recipe(recipe_path(preset, learner), [f"seed={seed}", *overrides])
    result = run(recipe, out=root / f"{preset}-{learner}-seed{seed}", device=device)
    return summary_row(preset, recipe.component("agent").component.name, seed, result.summary)


def run_yardstick(preset: str, name: str, overrides: list[str], root: Path, device: str,
                  learner: str = "dagger") -> dict | None:
    """A classical tuner on the recipe's filter and ``[eval]`` (same units and starts); None if not registered."""
    from tunekit.experiment.runner import run
    from tunekit.plugins import registry
    from tunekit.recipe import load_recipe, recipe_from_dict

    if YARDSTICKS[name]["kind"] not in registry("agent"):
        return None
    recipe = load_recipe(recipe_path(preset, learner), overrides)
    data = {key: value for key, value in recipe.data.items() if key not in ("train", "tune")}
    data["agent"] = dict(YARDSTICKS[name])
    data["observation"] = {"kind": "s11-db"}  # classical tuners read the measured groups, not the features
    data["env"] = {**data.get("env", {}), "num_envs": recipe.eval.num_envs, "max_steps": YARDSTICK_MAX_STEPS}
    data["eval"] = {**data.get("eval", {}), "max_steps": YARDSTICK_MAX_STEPS}
    data["name"] = f"{preset}-{name}"
    result = run(recipe_from_dict(data), out=root / f"{preset}-{name}", device=device)
    return summary_row(preset, name, None, result.summary)


def _spread(values: list, digits: int = 0) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    fmt = f"{{:.{digits}f}}"
    mean = fmt.format(statistics.fmean(values))
    return mean if len(values) == 1 else f"{mean} ({fmt.format(min(values))}-{fmt.format(max(values))})"


def table(rows: list[dict]) -> str:
    lines = ["| preset | agent | runs | held-out success % | mean steps | p90 steps | mean steps, all | steps / oracle "
             "| env steps to 95 % | s to 95 % | train s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["preset"], row["agent"]), []).append(row)
    for (preset, agent), runs in groups.items():
        reached = [r["env_steps_to_95"] for r in runs]
        learns = any(r["env_steps"] is not None for r in runs)
        missed = sum(v is None for v in reached)
        to_95 = _spread(reached) + (f" ({missed} never)" if learns and missed else "") if learns else "-"
        lines.append(
            f"| {preset} | {agent} | {len(runs)} | {_spread([100 * r['success'] for r in runs])} "
            f"| {_spread([r['mean_steps'] for r in runs], 1)} | {_spread([r['p90_steps'] for r in runs], 1)} "
            f"| {_spread([r['mean_steps_all'] for r in runs], 1)} | {_spread([r['oracle_ratio'] for r in runs], 2)} "
            f"| {to_95} | {_spread([r['seconds_to_95'] for r in runs]) if learns else '-'} "
            f"| {_spread([r['seconds'] for r in runs]) if learns else '-'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=PRESETS, help="presets of recipes/scale/ to run")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--quick", action="store_true", help=f"a short budget: {' '.join(QUICK)}")
    parser.add_argument("--agents", nargs="+", default=["learner", *YARDSTICKS],
                        help="which agents: learner (the recipe's), coordinate-search, model-tuner")
    parser.add_argument("--learner", default="dagger",
                        help="which scale recipes train the learner: dagger (recipes/scale/<preset>.toml, "
                             "the default) or ppo (recipes/scale/<preset>-ppo.toml)")
    parser.add_argument("--env-steps", type=int, help="training budget of every learner run (train.env_steps)")
    parser.add_argument("--episodes", type=int, help="test episodes of the final and periodic tests")
    parser.add_argument("--device", default="cpu", help="torch device of every run (cpu, cuda)")
    parser.add_argument("--out", help="keep the run folders here (default: a temporary folder)")
    parser.add_argument("--json", help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    os.environ.setdefault("TUNEKIT_QUIET", "1")
    import torch

    torch.set_num_threads(1)
    overrides = list(QUICK) if args.quick else []
    if args.env_steps:
        overrides.append(f"train.env_steps={args.env_steps}")
    if args.episodes:
        overrides += [f"eval.episodes={args.episodes}", f"train.eval_episodes={args.episodes}"]
    rows: list[dict] = []
    notes: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.out or tmp)
        root.mkdir(parents=True, exist_ok=True)
        for preset in args.presets:
            reason = skip_reason(preset, args.learner)
            if reason:
                notes.append(f"skipped {preset}: {reason}")
                print(notes[-1], file=sys.stderr, flush=True)
                continue
            for seed in args.seeds if "learner" in args.agents else []:
                start = time.perf_counter()
                rows.append(train_learner(preset, seed, overrides, root, args.device, args.learner))
                print(f"{preset} seed {seed}: {json.dumps(rows[-1])} ({time.perf_counter() - start:.0f} s)",
                      file=sys.stderr, flush=True)
            for name in [a for a in YARDSTICKS if a in args.agents]:
                row = run_yardstick(preset, name, overrides, root, args.device, args.learner)
                if row is None:
                    notes.append(f"{preset}: agent kind {YARDSTICKS[name]['kind']!r} is not registered; not compared")
                    continue
                rows.append(row)
                print(f"{preset} {name}: {json.dumps(row)}", file=sys.stderr, flush=True)
    print(table(rows))
    for note in dict.fromkeys(notes):
        print(f"note: {note}")
    if args.json:
        given = list(argv if argv is not None else sys.argv[1:])
        if "--out" in given:  # where the run folders were kept: not part of what reproduces the figures
            del given[given.index("--out"):given.index("--out") + 2]
        command = "python benchmarks/bench_scale.py " + " ".join(given)
        Path(args.json).write_text(json.dumps({"command": command.strip(), "rows": rows, "notes": notes,
                                               "quick": args.quick, "load_average": round(os.getloadavg()[0], 1)},
                                              indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
