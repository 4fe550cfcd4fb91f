"""The figures of ``docs/transfer.md``: the three transfer sources trained, then every documented transfer per seed.

    python benchmarks/bench_transfer.py --out /tmp/transfer-runs                  # print the rows
    python benchmarks/bench_transfer.py --out /tmp/transfer-runs --json benchmarks/results/transfer.json   # docs/transfer.md
    python benchmarks/bench_transfer.py --out /tmp/transfer-runs --seeds 1        # one placement seed

1. **Sources**, each one ``tunekit run RECIPE --out DIR/NAME`` as a user runs it (a child process, one
   torch thread, ``OMP_NUM_THREADS=1``; the recipes carry their own seed):

   - ``DIR/src-ppo``: ``recipes/transfer/source-paper-4.toml`` (PPO on paper-4 unit 0);
   - ``DIR/src-rand``: ``recipes/transfer/source-paper-4-randomized.toml`` (PPO, domain-randomised);
   - ``DIR/src-td3``: ``recipes/transfer/source-paper-4-td3.toml`` (TD3 on unit 0).

   A folder that already holds a finished run (``summary.json``) is reused as it is; one with a
   ``run.json`` but no summary is continued with ``tunekit run --resume``.
2. **Transfers**, for each placement seed N of ``--seeds`` (default 1 2 3), the commands of
   ``docs/transfer.md`` (``COMMANDS`` below, ``R`` = ``DIR``), each through the Python API behind
   ``tunekit transfer RECIPE seed=N ...`` (``tunekit.procedures.transfer.run_transfer``, one torch
   thread) into ``DIR/transfer-<start time>/<name>-seedN``. Each row of a run's ``summary.json`` is
   kept: the share of the 100 test episodes tuned and the mean steps over all of them (a failure
   counted at the limit, 50), and the base-scale oracle's mean steps from the same starts. A
   ``none`` row that two commands of one source, target and seed both evaluate is kept once.

With ``--json PATH`` the rows, the sources' own final tests, the wall seconds and the 1-minute load
average (min / max, sampled every 10 s) are written for ``benchmarks/doc_tables.py`` (kinds
``transfer`` and ``transfer-steps``); the output folder is stored as ``DIR``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shlex
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (folder under DIR, label in the tables, recipe)
SOURCES = [
    ("src-ppo", "PPO", "recipes/transfer/source-paper-4.toml"),
    ("src-rand", "randomised PPO", "recipes/transfer/source-paper-4-randomized.toml"),
    ("src-td3", "TD3", "recipes/transfer/source-paper-4-td3.toml"),
]
LABELS = {folder: label for folder, label, _ in SOURCES}

# (source folder, target, overrides after seed=N; R/ is the output folder). docs/transfer.md lists them.
COMMANDS = [
    *[("src-ppo", target, [f"transfer.kind={kind}", "transfer.source=R/src-ppo"])
      for target in ("paper-scaled", "nonlinear", "individual") for kind in ("linear", "mlp")],
    *[("src-rand", "individual", [f"transfer.kind={kind}", "transfer.source=R/src-rand"]) for kind in ("linear", "mlp")],
    ("src-rand", "paper-scaled", ["transfer.kind=linear", "transfer.source=R/src-rand"]),
    ("src-td3", "paper-scaled", ["transfer.kind=linear", "transfer.source=R/src-td3", 'transfer.baselines=["none","fine-tune"]']),
    # the domain-randomised policy as is, next to the single-unit PPO as is
    ("src-ppo", "individual", ["transfer.kind=none", "transfer.source=R/src-ppo", "transfer.randomized_source=R/src-rand",
                               'transfer.baselines=["none","randomized"]']),
]


class LoadSampler:
    """The 1-minute load average every ``period`` seconds while the benchmark runs (and at start and end)."""

    def __init__(self, period: float = 10.0):
        self.samples = [os.getloadavg()[0]]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(period,), daemon=True)
        self._thread.start()

    def _run(self, period: float) -> None:
        while not self._stop.wait(period):
            self.samples.append(os.getloadavg()[0])

    def stop(self) -> dict:
        self._stop.set()
        self._thread.join()
        self.samples.append(os.getloadavg()[0])
        return {"min": round(min(self.samples), 2), "max": round(max(self.samples), 2),
                "mean": round(sum(self.samples) / len(self.samples), 2), "samples": len(self.samples)}


def train_source(out: Path, folder: str, recipe: str) -> dict:
    """``tunekit run RECIPE --out DIR/FOLDER`` (or its ``--resume``, or nothing when it is finished): its final test."""
    path = out / folder
    command = [sys.executable, "-m", "tunekit", "run", recipe, "--out", str(path)]
    state = "reused"
    started = time.perf_counter()
    if not (path / "summary.json").is_file():
        state = "trained"
        if (path / "run.json").is_file():
            command, state = [sys.executable, "-m", "tunekit", "run", "--resume", str(path)], "resumed"
        print(f"{folder}: {shlex.join(command[1:])}", flush=True)
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{folder}: {shlex.join(command)} failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    summary = json.loads((path / "summary.json").read_text(encoding="utf-8"))
    evaluation, train = summary["eval"], summary.get("train", {})
    row = {"source": LABELS[folder], "folder": f"DIR/{folder}", "recipe": recipe, "state": state,
           "wall_s": round(time.perf_counter() - started, 1) if state != "reused" else None,
           "success_rate": evaluation["success_rate"], "mean_steps_all": evaluation["mean_steps_all"],
           "episodes": evaluation["episodes"], "units": evaluation.get("units"),
           "steps_to_zstar": evaluation.get("steps_to_zstar"),
           "env_steps": train.get("env_steps"), "train_seconds": train.get("seconds"),
           "env_steps_to_95": train.get("env_steps_to_95"), "stopped_early": train.get("stopped_early")}
    print(f"{folder} ({state}): final test {100 * row['success_rate']:.0f} % of {row['episodes']} "
          f"({row['units']} units), mean steps {row['mean_steps_all']:.2f}, {row['env_steps']} env steps", flush=True)
    return row


def run_command(out: Path, batch: Path, seed: int, source: str, target: str, overrides: list[str]) -> tuple[str, dict]:
    """One ``tunekit transfer recipes/transfer/TARGET.toml seed=N ...``: its documented form and its summary."""
    from tunekit.commands.shared import load_command_recipe
    from tunekit.procedures.transfer import run_transfer

    recipe = f"recipes/transfer/{target}.toml"
    rest = [f"seed={seed}", *[o.replace("=R/", f"={out}/") for o in overrides]]
    documented = shlex.join(["tunekit", "transfer", recipe, f"seed={seed}", *overrides])
    kind = next(o.split("=", 1)[1] for o in overrides if o.startswith("transfer.kind="))
    name = f"{target}-{source}-{kind}" + ("-randomized" if any("randomized" in o for o in overrides) else "")
    print(f"{documented}", flush=True)
    loaded = load_command_recipe(str(ROOT / recipe), tuple(rest))
    result = run_transfer(loaded, out=batch / f"{name}-seed{seed}", device="cpu")
    return documented, result.summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder of the source runs and transfer runs (DIR)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="placement seeds (seed=N)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here (benchmarks/doc_tables.py)")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    random.seed(0)
    torch.manual_seed(0)
    out, json_path = args.out.resolve(), args.json.resolve() if args.json else None
    os.chdir(ROOT)  # the recipes' relative paths, as from the repository root
    out.mkdir(parents=True, exist_ok=True)
    loads = LoadSampler()
    started = time.perf_counter()

    sources = [train_source(out, folder, recipe) for folder, _, recipe in SOURCES]
    batch = out / f"transfer-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    rows, commands, seen = [], [], set()
    for seed in args.seeds:
        for source, target, overrides in COMMANDS:
            begun = time.perf_counter()
            documented, summary = run_command(out, batch, seed, source, target, overrides)
            commands.append({"command": documented, "seed": seed, "wall_s": round(time.perf_counter() - begun, 1),
                             "inverse_validation_rmse": summary.get("inverse_model", {}).get("validation_rmse")})
            for result in summary["results"].values():
                if "error" in result:
                    raise SystemExit(f"{documented}: {result['mapping']} failed: {result['error']}")
                label = LABELS[source]
                if result["strategy"] == "randomized":
                    label = LABELS["src-rand"]
                row = {"source": label, "target": target, "mapping": result["strategy"], "k": result["pairs"] or None,
                       "seed": seed, "success": 100 * result["success_rate"], "successes": result["successes"],
                       "episodes": result["episodes"], "mean_steps_all": result["mean_steps_all"],
                       "mean_steps_tuned": result["mean_steps"], "oracle_steps_mean": result["oracle_steps_mean"],
                       "command": documented}
                key = (row["source"], target, row["mapping"], row["k"], seed)
                if key in seen:
                    continue
                seen.add(key)
                rows.append(row)
                k = "" if row["k"] is None else f" k={row['k']}"
                print(f"  {row['source']} -> {target} {row['mapping']}{k} seed {seed}: {row['successes']}/{row['episodes']} "
                      f"tuned, mean steps {row['mean_steps_all']:.2f} (oracle {row['oracle_steps_mean']:.2f})", flush=True)

    wall = time.perf_counter() - started
    load = loads.stop()
    print(f"{len(rows)} rows, {wall / 60:.1f} minutes wall, 1-minute load average {load['min']:.1f}-{load['max']:.1f}")
    if args.json:
        argv = ["python", "benchmarks/bench_transfer.py", "--out", "DIR"]
        if args.seeds != [1, 2, 3]:
            argv += ["--seeds", *map(str, args.seeds)]
        argv += ["--json", str(args.json)]
        json_path.parent.mkdir(parents=True, exist_ok=True)
        data = {"command": shlex.join(argv), "seeds": args.seeds, "sources": sources, "commands": commands, "rows": rows,
                "wall_s": round(wall, 1), "threads": 1, "load_average": load,
                "date": datetime.now().strftime("%Y-%m-%d")}
        json_path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {json_path}")


if __name__ == "__main__":
    main()
