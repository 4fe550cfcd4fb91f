"""Wang & Ou (2022) reproduced: direction vs distance vs no shaping reward, several seeds each.

Runs ``recipes/paper/ddpg-{direction,distance,none}.toml`` (the paper's DDPG with the Keras code's
exploration noise and output-layer initialisation, the direction term's window core) once per seed
as separate ``tunekit run`` processes (``nice -n 10``, one torch thread each, ``--jobs`` side by
side), then reads each run folder and prints one row per run:

- ``to 95 %``: ``train.episodes_to_95``, the training episodes completed before the first periodic
  test (one after every 4 training episodes, ``train.eval_episodes`` greedy episodes from fresh
  seeded starts) with at least 95 % of its episodes tuned; ``-`` when no test got there;
- ``held 95 %``: the training episodes before the first test from which every later test had >= 95 %
  (the first figure can be a lucky test; this one says the policy stayed good); ``-``: never;
- the final ``[eval]`` (100 greedy episodes): success rate, mean steps of the tuned episodes, mean
  steps of all episodes with a failure counted at the 200-step limit, limit hits per episode;
- ``saturated``: the share of the trained policy's greedy actions (screw components) at a bound
  (``|a| >= 0.99``) over the same 100 evaluation starts.

and per reward the median over seeds. It draws, per reward, ``fig8-<reward>.png`` (tuning steps of
every training episode and the periodic tests, one panel per seed: the paper's Fig. 8) and
``fig10-<reward>.png`` (accumulated training reward and the mean Q of the fixed 64-state set after
each episode, seeds overlaid: Fig. 10), and ``fig10-all.png`` with the three rewards together.

Variants (``--variants``) change one reading at a time, on one recipe:
``direction-dip`` (the direction term's dip core), ``direction-gaussian`` (Gaussian exploration noise
instead of the paper's), ``distance-weight1`` (the distance term with weight 1 instead of 10).

Usage::

    python benchmarks/reproduce_paper.py --seeds 1 2 3 --episodes 400 --jobs 3 --out runs/reproduction
    python benchmarks/reproduce_paper.py --out runs/reproduction --report-only      # table and plots again
    python benchmarks/reproduce_paper.py --rewards direction --variants direction-dip --seeds 1 --out runs/variants

Finished runs (a ``summary.json`` in their folder) are not run again. ``--minutes`` bounds each run's
wall clock, ``--until HH:MM`` (UTC) all of them: a run still training then gets SIGTERM (status ``interrupted``), and its figures come from
the rows it wrote and its latest checkpoint (every 8 episodes), which is evaluated with the same
``[eval]`` protocol (``tunekit eval``); the table says how many episodes each run reached. Jobs run in
seed-major order, so each batch of three holds one seed of every reward. Not a timed test: a
400-episode run needs 40,000-80,000 env steps, 10-60 minutes on a shared 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the report reads checkpoints in this process, not only in the runs it launches
REWARDS = ("direction", "distance", "none")
VARIANTS = {
    "direction-dip": ("direction", ["reward.direction.core=dip"]),
    "direction-gaussian": ("direction", ["agent.noise=gaussian"]),
    "distance-weight1": ("distance", ["reward.distance.weight=1"]),
}
SATURATION_LEVEL = 0.99  # |action| at or above this counts as at a bound (actor units, bounds +-1)
TARGET = 0.95
MIN_RUN_SECONDS = 180  # a run with less time left than this is not started


def run_name(setting: str, seed: int) -> str:
    return f"{setting}-seed{seed}"


def launch(setting: str, seed: int, episodes: int, out: Path, minutes: float | None = None,
           until: float | None = None) -> tuple[str, int, float]:
    """One ``tunekit run`` in its own niced process, stopped (SIGTERM) after ``minutes`` or at the
    epoch time ``until``, whichever comes first; returns (setting, return code, seconds)."""
    reward, extra = (setting, []) if setting in REWARDS else VARIANTS[setting]
    folder = out / run_name(setting, seed)
    if (folder / "summary.json").exists():
        return setting, 0, 0.0
    limits = [minutes * 60] if minutes is not None else []
    if until is not None:
        limits.append(until - time.time())
    timeout = min(limits) if limits else None
    if timeout is not None and timeout < MIN_RUN_SECONDS:
        print(f"{run_name(setting, seed)}: not started, {timeout / 60:.1f} minutes left", file=sys.stderr)
        return setting, 0, 0.0
    command = ["nice", "-n", "10", sys.executable, "-m", "tunekit", "run", str(ROOT / f"recipes/paper/ddpg-{reward}.toml"),
               f"seed={seed}", f"train.episodes={episodes}", "train.torch_threads=1", "train.checkpoint_every_episodes=8",
               *extra, "--out", str(folder)]
    start = time.perf_counter()
    folder.parent.mkdir(parents=True, exist_ok=True)
    with open(out / f"{run_name(setting, seed)}.log", "w") as log:
        process = subprocess.Popen(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                   env={**_environ(), "TUNEKIT_QUIET": "1"})
        try:
            code = process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.terminate()  # the run folder marks itself interrupted; its checkpoints stay
            code = process.wait()
            code = 0 if (folder / "checkpoints" / "LATEST").exists() else code
    return setting, code, time.perf_counter() - start


def _environ() -> dict[str, str]:
    import os

    return {**os.environ, "PYTHONPATH": str(ROOT) + (os.pathsep + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else "")}


def saturation_share(folder: Path) -> float:
    """Share of the trained policy's greedy action components at a bound, over the eval starts."""
    import torch

    from tunekit.runs import load_trained

    torch.set_num_threads(1)
    built = load_trained(folder).built
    settings = built.recipe.eval
    env = built.env.spawn(num_envs=settings.episodes, seed=settings.seed, auto_reset=False, randomize_units=False,
                          max_steps=settings.max_steps or built.recipe.env.max_steps)
    obs = env.get_observations()
    saturated = total = 0
    with torch.no_grad():
        for _ in range(env.max_episode_length):
            active = ~env.finished
            if not active.any():
                break
            actions = built.agent.act(obs, explore=False)
            saturated += int((actions[active].abs() >= SATURATION_LEVEL).sum())
            total += int(actions[active].numel())
            obs, _, _, _ = env.step(actions)
    return saturated / max(total, 1)


def _rows(folder: Path) -> list[dict]:
    rows = []
    for line in (folder / "metrics.jsonl").read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # the last line of a run stopped while writing it
            break
    return rows


def read_run(folder: Path) -> dict | None:
    """The figures of one run folder: a finished run's summary, or for a run stopped by ``--minutes``
    its rows and an evaluation of its latest checkpoint (None when it has neither)."""
    path = folder / "summary.json"
    if path.exists():
        summary = json.loads(path.read_text())
        train, ev, cut = summary["train"], summary["eval"], False
        episodes, env_steps, seconds = train["episodes"], train["env_steps"], train["seconds"]
    else:
        import torch

        from tunekit.runfolder import RunFolder
        from tunekit.experiment.training import evaluate_run

        checkpoint = RunFolder.open(folder).policy_checkpoint() if (folder / "checkpoints").exists() else None
        if checkpoint is None:
            return None
        loop = torch.load(checkpoint, map_location="cpu", weights_only=False)["loop"]
        episodes, env_steps, seconds, cut = loop["episodes"], loop["env_steps"], loop["seconds"], True
        evals = sorted(folder.glob("eval-*.json"))
        ev = json.loads(evals[-1].read_text())["eval"] if evals else evaluate_run(folder)["eval"]
    rows = _rows(folder)
    tests = [r for r in rows if r.get("type") == "test"]
    first = next((t["episode"] for t in tests if t["success_rate"] >= TARGET), None)  # = train.episodes_to_95
    held = next((t["episode"] for i, t in enumerate(tests) if all(u["success_rate"] >= TARGET for u in tests[i:])), None)
    return {
        "episodes": episodes, "env_steps": env_steps, "seconds": seconds, "cut": cut,
        "trained_episodes": max((r["episode"] for r in rows if r.get("type") == "episode"), default=0),
        "to_95": first, "held_95": held, "test_episodes": len(tests[0]["steps"]) if tests else 0,
        "success": ev["success_rate"], "mean_steps": ev["mean_steps"], "mean_steps_all": ev["mean_steps_all"],
        "limit_hits": ev["limit_hits_mean"], "saturated": saturation_share(folder),
        "episode_rows": [r for r in rows if r.get("type") == "episode"], "tests": tests,
    }


def _fmt(value, spec: str = "") -> str:
    return "-" if value is None else format(value, spec)


def table(results: dict[str, dict[int, dict]]) -> str:
    head = (f"{'setting':<20} {'seed':>4} {'episodes':>8} {'env steps':>9} {'to 95 %':>7} {'held 95 %':>9} "
            f"{'success':>7} {'steps':>6} {'steps all':>9} {'limit hits':>10} {'saturated':>9} {'minutes':>7}")
    lines = [head, "-" * len(head)]
    for setting, runs in results.items():
        for seed, r in sorted(runs.items()):
            episodes = f"{r['episodes']}{'*' if r['cut'] else ''}"
            lines.append(
                f"{setting:<20} {seed:>4} {episodes:>8} {r['env_steps']:>9} {_fmt(r['to_95']):>7} {_fmt(r['held_95']):>9} "
                f"{r['success']:>7.2f} {_fmt(r['mean_steps'], '.1f'):>6} {r['mean_steps_all']:>9.1f} {r['limit_hits']:>10.1f} "
                f"{r['saturated']:>9.2f} {r['seconds'] / 60:>7.1f}")
        if len(runs) > 1:
            reached = [r["to_95"] for r in runs.values() if r["to_95"] is not None]
            lines.append(
                f"{setting + ' median':<20} {'':>4} {'':>8} {statistics.median(r['env_steps'] for r in runs.values()):>9.0f} "
                f"{_fmt(statistics.median(reached) if len(reached) == len(runs) else None, '.0f'):>7} {'':>9} "
                f"{statistics.median(r['success'] for r in runs.values()):>7.2f} {'':>6} "
                f"{statistics.median(r['mean_steps_all'] for r in runs.values()):>9.1f} "
                f"{statistics.median(r['limit_hits'] for r in runs.values()):>10.1f} "
                f"{statistics.median(r['saturated'] for r in runs.values()):>9.2f}  ({len(reached)}/{len(runs)} seeds reached 95 %)")
    if any(r["cut"] for runs in results.values() for r in runs.values()):
        lines.append("* stopped by --minutes/--until: the final figures are its latest checkpoint's, trained that many episodes")
    return "\n".join(lines)


def plots(results: dict[str, dict[int, dict]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    colours = {"direction": "tab:blue", "distance": "tab:green", "none": "tab:red"}
    for setting, runs in results.items():
        seeds = sorted(runs)
        fig, axes = plt.subplots(1, len(seeds), figsize=(4.2 * len(seeds), 3.6), sharey=True, squeeze=False)
        for ax, seed in zip(axes[0], seeds):
            r = runs[seed]
            eps = r["episode_rows"]
            ax.plot([e["episode"] for e in eps], [e["steps"] for e in eps], lw=0.6, color="tab:blue", label="training")
            ax.plot([t["episode"] for t in r["tests"]], [t["mean_steps_all"] for t in r["tests"]], lw=1.0,
                    color="tab:orange", label=f"test (mean of {r['test_episodes']}, failure = 200)")
            if r["to_95"] is not None:
                ax.axvline(r["to_95"], color="black", ls="--", lw=0.8, label=f"first test >= 95 %: {r['to_95']}")
            ax.set(title=f"{setting}, seed {seed}", xlabel="training episode", ylim=(0, 205))
            ax.legend(fontsize=7, loc="upper right")
        axes[0][0].set_ylabel("tuning steps")
        fig.tight_layout()
        paths.append(out / f"fig8-{setting}.png")
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)

        fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
        for seed in seeds:
            eps = runs[seed]["episode_rows"]
            total, accumulated = 0.0, []
            for e in eps:
                total += e["return"]
                accumulated.append(total)
            x = [e["episode"] for e in eps]
            left.plot(x, accumulated, lw=1.0, label=f"seed {seed}")
            right.plot([e["episode"] for e in eps if e.get("q_fixed") is not None],
                       [e["q_fixed"] for e in eps if e.get("q_fixed") is not None], lw=1.0, label=f"seed {seed}")
        left.set(title=f"{setting}: accumulated reward", xlabel="training episode", ylabel="sum of episode returns")
        right.set(title=f"{setting}: mean Q of the fixed 64 states", xlabel="training episode", ylabel="Q(s, mu(s))")
        left.legend(fontsize=7)
        right.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / f"fig10-{setting}.png")
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)

    rewards = [s for s in REWARDS if s in results]
    if len(rewards) > 1:
        fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
        for setting in rewards:
            for i, seed in enumerate(sorted(results[setting])):
                eps = results[setting][seed]["episode_rows"]
                total, accumulated = 0.0, []
                for e in eps:
                    total += e["return"]
                    accumulated.append(total)
                label = setting if i == 0 else None
                left.plot([e["episode"] for e in eps], accumulated, color=colours[setting], lw=0.9, alpha=0.8, label=label)
                q = [(e["episode"], e["q_fixed"]) for e in eps if e.get("q_fixed") is not None]
                right.plot([a for a, _ in q], [b for _, b in q], color=colours[setting], lw=0.9, alpha=0.8, label=label)
        left.set(title="accumulated reward (every seed)", xlabel="training episode", ylabel="sum of episode returns")
        right.set(title="mean Q of the fixed 64 states", xlabel="training episode", ylabel="Q(s, mu(s))")
        left.legend(fontsize=8)
        right.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "fig10-all.png")
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rewards", nargs="*", default=list(REWARDS), choices=REWARDS)
    parser.add_argument("--variants", nargs="*", default=[], choices=sorted(VARIANTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--episodes", type=int, default=400, help="training episodes per run (the paper: 400)")
    parser.add_argument("--jobs", type=int, default=3, help="runs side by side (one torch thread each)")
    parser.add_argument("--minutes", type=float, help="stop each run after this many minutes (wall clock)")
    parser.add_argument("--until", help="stop every run at this UTC time of today, HH:MM")
    parser.add_argument("--out", default="runs/reproduction", help="where the run folders go")
    parser.add_argument("--plots", default="docs/reproduction", help="where the PNGs go")
    parser.add_argument("--report-only", action="store_true", help="read the run folders, run nothing")
    args = parser.parse_args()
    out = Path(args.out).resolve()
    settings = [*args.rewards, *args.variants]
    jobs = [(s, seed) for seed in args.seeds for s in settings]
    until = None
    if args.until:
        from datetime import datetime, timezone

        hours, minutes = map(int, args.until.split(":"))
        until = datetime.now(timezone.utc).replace(hour=hours, minute=minutes, second=0, microsecond=0).timestamp()
    if not args.report_only:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            for setting, code, seconds in pool.map(lambda job: launch(job[0], job[1], args.episodes, out, args.minutes, until), jobs):
                if code != 0:
                    print(f"{setting}: tunekit run exited {code}; see its log in {out}", file=sys.stderr)
    results: dict[str, dict[int, dict]] = {}
    for setting, seed in sorted(jobs, key=lambda job: (settings.index(job[0]), job[1])):
        r = read_run(out / run_name(setting, seed))
        if r is not None:
            results.setdefault(setting, {})[seed] = r
    print(table(results))
    if results:
        for path in plots(results, Path(args.plots)):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
