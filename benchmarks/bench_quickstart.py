"""The quick start's figures: ``tunekit run recipes/quickstart.toml seed=N`` for each seed, as a user runs it.

    python benchmarks/bench_quickstart.py --json benchmarks/results/quickstart.json
    python benchmarks/bench_quickstart.py --set train.env_steps=60000 --set train.eval_every_episodes=200 \\
        --json benchmarks/results/quickstart-60k.json
    python benchmarks/bench_quickstart.py --recipe recipes/quickstart.toml --recipe recipes/bench-like/td3.toml \\
        --json benchmarks/results/bench-like.json          # other recipes, each seed of each

A classical tuner's recipe (``learns = false``) runs once, whatever the seeds.

Each seed is one fresh ``tunekit run`` (one torch thread, ``OMP_NUM_THREADS=1``) into its own run
folder; the figures are read back from the folder's ``summary.json`` (the final 100-episode test on
100 held-out units, the periodic tests) and the command's CPU time (user + system of the child
process: what one idle core would take; the wall clock on a shared machine is printed beside it).
The README's quick-start table and ``docs/scale.md``'s per-seed table are rendered from the JSON
(``benchmarks/doc_tables.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECIPE = "recipes/quickstart.toml"


def timed_run(command: list[str], cwd: Path, env: dict[str, str], out: Path, what: str) -> tuple[dict, float, float]:
    """Run a ``tunekit run ... --out OUT`` command: its ``summary.json``, wall seconds and CPU seconds (user +
    system of the child); a failure stops the benchmark with the command and the end of its stderr."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{what}: {shlex.join(command)} failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return json.loads((out / "summary.json").read_text(encoding="utf-8")), wall, cpu


def run_seed(seed: int, sets: list[str], out: Path, recipe: str = RECIPE) -> dict:
    """One ``tunekit run RECIPE seed=N``: its summary's figures and its CPU seconds."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "tunekit", "run", recipe, f"seed={seed}", *sets, "--out", str(out)]
    summary, wall, cpu = timed_run(command, ROOT, env, out, f"seed {seed}")
    evaluation, train = summary["eval"], summary["train"]
    return {
        "recipe": recipe,
        "learns": bool(train.get("learns", True)),
        "seed": seed,
        "success_rate": evaluation["success_rate"],
        "episodes": evaluation["episodes"],
        "mean_steps": evaluation["mean_steps"],
        "mean_steps_all": evaluation["mean_steps_all"],
        "oracle_steps": evaluation["oracle_steps_mean"],
        "steps_to_zstar": evaluation.get("steps_to_zstar"),
        "oracle_ratio_all": evaluation["oracle_ratio_all"],
        "oracle_ratio": evaluation["oracle_ratio"],
        "env_steps": train["env_steps"],
        "env_steps_to_95": train.get("env_steps_to_95"),
        "tests": train.get("tests"),
        "train_s": train.get("seconds"),
        "cpu_s": round(cpu, 1),
        "wall_s": round(wall, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--recipe", dest="recipes", action="append", default=None, metavar="RECIPE",
                        help=f"a recipe to run (repeatable; default {RECIPE})")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="a recipe override for every seed (repeatable)")
    parser.add_argument("--out", type=Path, default=None, help="where the run folders go (default a temporary folder)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here (for benchmarks/doc_tables.py)")
    args = parser.parse_args()
    base = args.out or Path(tempfile.mkdtemp(prefix="tunekit-quickstart-"))
    rows = []
    load = os.getloadavg()[0]
    recipes = args.recipes or [RECIPE]
    for recipe in recipes:
        for seed in args.seeds:
            row = run_seed(seed, args.sets, base / f"{Path(recipe).stem}-{Path(recipe).parent.name}-seed-{seed}", recipe)
            rows.append(row)
            first = row["env_steps_to_95"]
            print(f"{recipe} seed {seed}: {row['success_rate']:.0%} tuned, {row['mean_steps']:.2f} steps "
                  f"({row['oracle_ratio_all']:.2f}x the oracle's {row['oracle_steps']:.2f}, all episodes), first test "
                  f">= 95 % at {first} env steps, {row['cpu_s']:.0f} CPU s ({row['wall_s']:.0f} s wall)", flush=True)
            if not row["learns"]:
                break  # a classical tuner does not depend on the training seed
    argv = ["python", "benchmarks/bench_quickstart.py", *sum((["--recipe", r] for r in args.recipes or []), []),
            *sum((["--set", s] for s in args.sets), [])]
    if args.seeds != [1, 2, 3]:
        argv += ["--seeds", *map(str, args.seeds)]
    if args.json:
        argv += ["--json", str(args.json)]
    result = {"command": shlex.join(argv), "recipe": recipes[0], "recipes": recipes, "sets": args.sets, "load_average": round(load, 1),
              "rows": rows}
    if args.json:
        path = args.json if args.json.is_absolute() else ROOT / args.json
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
