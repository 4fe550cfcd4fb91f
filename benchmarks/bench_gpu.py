"""The GPU figures of issue 24, as one prepared script: env steps/s at 1,024-16,384 envs and DAgger to 95 % on cavity-12.

    python benchmarks/bench_gpu.py --device cuda --json benchmarks/results/gpu.json   # on a machine with a GPU
    python benchmarks/bench_gpu.py --smoke                                          # a few seconds on the CPU

Sections, each with its CPU reference measured in the same run:

- ``env``: ``TuningEnv.step`` (physics, observation, reward, auto-reset; random actions) and
  ``filter.measure`` alone, batched over 1,024 / 4,096 / 16,384 envs of paper-4, chebyshev-8 with
  coupling screws and cavity-12 with coupling screws, float32, on the device; the same at 1,024
  envs on the CPU (every CPU thread torch has). Each rate is timed with the device synchronised.
- ``dagger``: ``tunekit run recipes/scale/cavity-12.toml seed=N --device DEVICE`` (the DAgger student,
  256 envs as committed, and ``env.num_envs=1024``), training stopped at the first periodic test
  >= 95 % (``train.stop_at_success_rate=0.95``): wall seconds and env steps to 95 %, then the final
  100-episode test on held-out units. The CPU reference for this one is ``docs/scale.md``'s table
  (``bench_scale.py``), measured on the project's machine: the GPU machine's CPU is another CPU.

The whole script is sized to about 8 minutes on one H100 (``--sections``, ``--sizes``, ``--seeds``
trim it). Without a GPU, ``--device cuda`` stops with a one-line reason; ``--smoke`` runs every
section small on the CPU (what ``tests/test_bench_gpu.py`` runs, so the script does not rot).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_env import bench_batched  # noqa: E402
DESIGNS = {
    "paper-4": {"preset": "paper-4"},
    "chebyshev-8 + coupling screws": {"preset": "chebyshev-8", "coupling_screws": True},
    "cavity-12 + coupling screws": {"preset": "cavity-12", "coupling_screws": True},
}


def env_rates(design: dict, num_envs: int, device: str, seconds: float) -> dict:
    """``{"physics": evals/s, "env": env steps/s}`` of one design at ``num_envs`` on ``device`` (wall clock,
    the device synchronised: ``bench_env.bench_batched``)."""
    params = {k: v for k, v in design.items() if k != "preset"}
    (physics, _), (stepped, _) = bench_batched(design["preset"], num_envs, seconds, device, params or None)
    return {"physics": physics, "env": stepped}


def section_env(device: str, sizes: list[int], designs: list[str], seconds: float, cpu_envs: int) -> list[dict]:
    print(f"## env steps/s, float32 (device {device}; CPU reference at {cpu_envs} envs, {torch.get_num_threads()} threads)")
    print("| design | envs | device | physics evals/s | env steps/s | env / CPU env at the reference size |")
    print("|---|---:|---|---:|---:|---:|")
    rows = []
    for name in designs:
        cpu = env_rates(DESIGNS[name], cpu_envs, "cpu", seconds)
        rows.append({"design": name, "num_envs": cpu_envs, "device": "cpu", **cpu})
        print(f"| {name} | {cpu_envs:,} | cpu | {cpu['physics']:,.0f} | {cpu['env']:,.0f} | 1.00 |", flush=True)
        for size in sizes if device != "cpu" else []:
            try:
                got = env_rates(DESIGNS[name], size, device, seconds)
            except torch.OutOfMemoryError:
                print(f"| {name} | {size:,} | {device} | out of memory | | |", flush=True)
                torch.cuda.empty_cache()
                continue
            rows.append({"design": name, "num_envs": size, "device": device, **got})
            print(f"| {name} | {size:,} | {device} | {got['physics']:,.0f} | {got['env']:,.0f} | "
                  f"{got['env'] / cpu['env']:.1f} |", flush=True)
    print()
    return rows


def dagger_run(seed: int, device: str, sets: list[str], out: Path) -> dict:
    """One ``tunekit run recipes/scale/cavity-12.toml`` stopped at 95 %: wall s, env steps to 95 %, final test."""
    from tunekit.experiment.runner import run
    from tunekit.recipe import load_recipe

    recipe = load_recipe(ROOT / "recipes" / "scale" / "cavity-12.toml",
                         [f"seed={seed}", "train.stop_at_success_rate=0.95", *sets])
    started = time.perf_counter()
    summary = run(recipe, out=out, device=device).summary
    wall = time.perf_counter() - started
    ev, tr = summary["eval"], summary["train"]
    return {"seed": seed, "device": device, "sets": sets, "wall_s": round(wall, 1), "train_s": tr.get("seconds"),
            "env_steps": tr.get("env_steps"), "env_steps_to_95": tr.get("env_steps_to_95"),
            "seconds_to_95": tr.get("seconds_to_95"), "success": ev["success_rate"], "oracle_ratio": ev.get("oracle_ratio"),
            "mean_steps": ev["mean_steps"]}


def section_dagger(device: str, seeds: list[int], variants: list[list[str]], root: Path) -> list[dict]:
    print(f"## DAgger student on cavity-12 + coupling screws, stopped at the first periodic test >= 95 % ({device})")
    print("| seed | settings | s to 95 % | env steps to 95 % | wall s, whole run | held-out success | steps / oracle |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    rows = []
    for sets in variants:
        for seed in seeds:
            row = dagger_run(seed, device, sets, root / f"cavity-12-{'-'.join(sets) or 'as-committed'}-seed{seed}")
            rows.append(row)
            to_95 = "-" if row["seconds_to_95"] is None else f"{row['seconds_to_95']:.0f}"
            steps_95 = "-" if row["env_steps_to_95"] is None else f"{row['env_steps_to_95']:,}"
            print(f"| {seed} | {' '.join(sets) or 'as committed (256 envs)'} | {to_95} | {steps_95} | {row['wall_s']:.0f} | "
                  f"{100 * row['success']:.0f} % | {row['oracle_ratio'] or float('nan'):.2f} |", flush=True)
    print()
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda", help="the device to measure (default cuda)")
    parser.add_argument("--sections", nargs="+", default=["env", "dagger"], choices=["env", "dagger"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1024, 4096, 16384], help="env batch sizes on the device")
    parser.add_argument("--designs", nargs="+", default=list(DESIGNS), choices=list(DESIGNS))
    parser.add_argument("--seconds", type=float, default=2.0, help="timing window per rate")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--smoke", action="store_true", help="every section, small, on the CPU (a few seconds)")
    parser.add_argument("--json", type=Path, help="write the rows here")
    args = parser.parse_args(argv)
    os.environ.setdefault("TUNEKIT_QUIET", "1")
    variants = [[], ["env.num_envs=1024"]]
    cpu_envs = 1024
    if args.smoke:
        args.device, args.sizes, args.designs, args.seconds, args.seeds = "cpu", [], ["paper-4"], 0.05, [1]
        cpu_envs = 16
        variants = [["env.num_envs=16", "train.env_steps=256", "train.eval_every_episodes=64", "train.eval_episodes=2",
                     "eval.episodes=2", "eval.num_envs=2"]]
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"bench_gpu: --device {args.device}, but torch {torch.__version__} sees no CUDA device here; run it on a "
              "machine with a GPU, or --smoke / --device cpu", file=sys.stderr)
        return 2
    device_name = torch.cuda.get_device_name(0) if args.device.startswith("cuda") else platform.processor() or "cpu"
    print(f"# bench_gpu: {device_name}; torch {torch.__version__}; {os.cpu_count()} CPUs\n")
    result = {"command": "python benchmarks/bench_gpu.py " + shlex.join(argv if argv is not None else sys.argv[1:]),
              "device": device_name}
    if "env" in args.sections:
        result["env"] = section_env(args.device, args.sizes, args.designs, args.seconds, cpu_envs)
    if "dagger" in args.sections:
        with tempfile.TemporaryDirectory() as tmp:
            result["dagger"] = section_dagger(args.device, args.seeds, variants, Path(tmp))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
