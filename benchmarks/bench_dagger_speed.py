"""DAgger on cavity-12 to 95 % held-out success, this checkout against a reference checkout, side by side.

    git worktree add /tmp/tunekit-before ab42f8c            # the code before the speed work (issue 24)
    python benchmarks/bench_dagger_speed.py --baseline /tmp/tunekit-before --json benchmarks/results/dagger-speed.json

Each round runs ``tunekit run recipes/scale/cavity-12.toml seed=N train.stop_at_success_rate=0.95`` once
in each checkout, one after the other (so both see the same load), as fresh processes with one
torch thread and the built-in components only (``TUNEKIT_DISABLE_PLUGIN_AUTOLOAD=1``: an installed
plugin is built for one of the two checkouts): the run stops at its first periodic test (100 held-out episodes) with >= 95 % tuned,
then takes its final test on 100 other held-out units. Per run: the command's wall and CPU seconds
(start-up, build, training to 95 %, final test), the training seconds to 95 % from the summary, and
the final held-out success, so the speed-up is read at the same success.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_quickstart import timed_run  # noqa: E402

RECIPE = "recipes/scale/cavity-12.toml"


def run_once(tree: Path, seed: int, out: Path) -> dict:
    """One stopped-at-95 % run of the cavity-12 student in ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "TUNEKIT_QUIET": "1",
           "TUNEKIT_DISABLE_PLUGIN_AUTOLOAD": "1"}
    command = [sys.executable, "-m", "tunekit", "run", RECIPE, f"seed={seed}", "train.stop_at_success_rate=0.95",
               "--out", str(out)]
    summary, wall, cpu = timed_run(command, tree, env, out, str(tree))
    return {"seed": seed, "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
            "seconds_to_95": summary["train"].get("seconds_to_95"), "env_steps_to_95": summary["train"].get("env_steps_to_95"),
            "env_steps": summary["train"]["env_steps"], "success": summary["eval"]["success_rate"],
            "oracle_ratio": summary["eval"].get("oracle_ratio")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", type=Path, required=True, help="the reference checkout (a git worktree)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    trees = {"this checkout": ROOT, "baseline": args.baseline.resolve()}
    commits = {name: subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True,
                                    text=True).stdout.strip() for name, tree in trees.items()}
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            for name, tree in trees.items():
                row = {"tree": name, "commit": commits[name], **run_once(tree, seed, Path(tmp) / f"{name[:4]}-{seed}")}
                rows.append(row)
                print(json.dumps(row), flush=True)
    print(f"\n| checkout | commit | seed | s to 95 % (training) | env steps to 95 % | wall s, whole command | CPU s | "
          "held-out success |")
    print("|---|---|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['tree']} | {r['commit']} | {r['seed']} | {r['seconds_to_95']} | {r['env_steps_to_95']} | "
              f"{r['wall_s']} | {r['cpu_s']} | {100 * r['success']:.0f} % |")
    mine = [r for r in rows if r["tree"] == "this checkout"]
    base = [r for r in rows if r["tree"] == "baseline"]
    for key in ("seconds_to_95", "wall_s", "cpu_s"):
        pairs = [b[key] / m[key] for m, b in zip(mine, base) if m[key] and b[key]]
        if pairs:
            print(f"baseline / this checkout, {key}: {statistics.fmean(pairs):.2f}x (per seed "
                  f"{', '.join(f'{p:.2f}' for p in pairs)})")
    if args.json:
        record = {"command": "python benchmarks/bench_dagger_speed.py --baseline BASELINE "
                             + shlex.join(["--seeds", *map(str, args.seeds), "--json", str(args.json)]),
                  "commits": commits, "load_average": round(os.getloadavg()[0], 1), "rows": rows}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
