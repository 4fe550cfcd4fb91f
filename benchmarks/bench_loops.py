"""Where a TD3 and a PPO training loop at 256 envs spend their time (issue 24).

    python benchmarks/bench_loops.py                         # TD3 and PPO on paper-4, the split and env steps/s
    python benchmarks/bench_loops.py --agents td3 --preset chebyshev-6 --profile   # plus cProfile's top functions
    python benchmarks/bench_loops.py --fingerprint           # a digest of the trained weights and metrics rows

Each loop is the training loop ``tunekit run`` drives (``TrainingLoop.run``: the agent, the env, the
per-step records, metrics rows and TensorBoard scalars), on a recipe of its own: TD3 is
``recipes/quickstart.toml`` (complex S11 in dB), PPO ``recipes/agents/ppo.toml`` with the same
observation, both at ``env.num_envs = 256`` and without periodic tests (they are evaluation, not
training). The time is split by wrapping the functions that do each kind of work (exclusive time,
nested wrappers subtract, a CUDA device is synchronised at every boundary):

- ``network``: forward, backward and optimiser of the agent (TD3 ``act``/``update``, rsl-rl's ``act``,
  ``update``, ``compute_returns``);
- ``physics``: ``filter.measure`` (coupling matrix and response);
- ``env``: the rest of ``TuningEnv.step`` (screw moves, dB curve, margin, episode books, resets,
  observation groups);
- ``obs/reward``: the policy features (``Observation.__call__``) and the reward terms;
- ``storage``: the replay buffer (add, sample) or rsl-rl's rollout storage;
- ``other``: everything else (the loop's records, metrics rows, TensorBoard, Python in between).
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import functools
import hashlib
import inspect
import io
import json
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

for _threads in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_threads, "1")
os.environ.setdefault("TUNEKIT_QUIET", "1")  # no progress lines

import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RECIPES = {"td3": ROOT / "recipes" / "quickstart.toml", "ppo": ROOT / "recipes" / "agents" / "ppo.toml"}
OVERRIDES = {
    "td3": [],
    "ppo": ["observation.kind=s11-db", "observation.complex_s11=true"],
}
_END = object()
CATEGORIES = ("network", "physics", "env", "obs/reward", "storage", "other")


def build_loop(agent: str, preset: str, env_steps: int, folder: Path, device: str = "cpu", seed: int = 1,
               num_envs: int = 256):
    """A ``TrainingLoop`` over a fresh run folder, as ``tunekit run`` builds it, for ``env_steps`` env steps."""
    from torch.utils.tensorboard import SummaryWriter

    from tunekit.experiment.loop import TrainingLoop
    from tunekit.recipe import load_recipe
    from tunekit.runfolder import RunFolder
    from tunekit.runs.build import build

    overrides = [f"filter.preset={preset}", f"env.num_envs={num_envs}", f"train.env_steps={env_steps}",
                 "train.eval_every_episodes=100000000", "train.checkpoint_every_episodes=100000000",
                 f"seed={seed}", *OVERRIDES[agent]]
    recipe = load_recipe(RECIPES[agent], overrides)
    torch.manual_seed(recipe.seed)
    built = build(recipe, device)
    run_folder = RunFolder.create(recipe.name, out=folder)
    writer = SummaryWriter(log_dir=str(run_folder.path), flush_secs=10)
    return TrainingLoop(built, run_folder, writer), writer


def _quiet_console():
    from rich.console import Console

    return Console(file=io.StringIO(), quiet=True)


class Split:
    """Exclusive CPU time of this process per category of the functions wrapped by ``patch`` (a stack
    of timers): CPU time, not wall time, so that other jobs on a shared machine do not land in a category."""

    def __init__(self, device: torch.device):
        self.seconds = dict.fromkeys(CATEGORIES, 0.0)
        self.stack: list[list] = []  # [category, start, nested seconds]
        self.sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    def wrap(self, category: str, fn):
        if inspect.isgeneratorfunction(fn):  # time each item it yields, not the generator's creation
            @functools.wraps(fn)
            def timed_items(*args, **kwargs):
                items = fn(*args, **kwargs)
                step = self.wrap(category, lambda: next(items, _END))
                while (item := step()) is not _END:
                    yield item
            return timed_items

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self.sync()
            frame = [category, time.process_time(), 0.0]
            self.stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                self.sync()
                elapsed = time.process_time() - frame[1]
                self.stack.pop()
                self.seconds[category] += elapsed - frame[2]
                if self.stack:
                    self.stack[-1][2] += elapsed
        return timed


def _targets(agent: str):
    """``(owner, attribute, category)`` of the functions that do each kind of work."""
    from tunekit.agents.replay import ReplayBuffer
    from tunekit.env.tuning_env import TuningEnv
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter
    from tunekit.observations.base import Observation
    from tunekit.rewards.base import RewardTerm

    targets = [(TuningEnv, "step", "env"), (CouplingMatrixFilter, "measure", "physics"),
               (ReplayBuffer, "add", "storage"), (ReplayBuffer, "sample", "storage")]
    targets += [(cls, "__call__", "obs/reward") for cls in _subclasses(Observation) + _subclasses(RewardTerm)
                if "__call__" in vars(cls)]
    if agent == "td3":
        from tunekit.agents.off_policy import OffPolicyAgent
        from tunekit.agents.td3 import TD3

        targets += [(OffPolicyAgent, "act", "network"), (TD3, "update", "network")]
    else:
        from rsl_rl.algorithms import PPO as RslPPO
        from rsl_rl.storage import RolloutStorage

        targets += [(RslPPO, "act", "network"), (RslPPO, "update", "network"), (RslPPO, "compute_returns", "network"),
                    (RolloutStorage, "add_transition", "storage")]
        targets += [(RolloutStorage, name, "storage") for name in ("mini_batch_generator",) if hasattr(RolloutStorage, name)]
    return targets


def _subclasses(cls):
    out = [cls]
    for sub in cls.__subclasses__():
        out += _subclasses(sub)
    return out


@contextlib.contextmanager
def patch(agent: str, split: Split):
    saved = []
    for owner, name, category in _targets(agent):
        original = vars(owner)[name]
        saved.append((owner, name, original))
        setattr(owner, name, split.wrap(category, original))
    try:
        yield
    finally:
        for owner, name, original in reversed(saved):
            setattr(owner, name, original)


def measure(agent: str, preset: str, env_steps: int, device: str = "cpu", profile: bool = False,
            split: bool = True, top: int = 30, sort: str = "tottime") -> dict:
    """Train ``agent`` for ``env_steps`` env steps; wall seconds, env steps/s, the split, the fingerprint."""
    with tempfile.TemporaryDirectory() as tmp:
        loop, writer = build_loop(agent, preset, env_steps, Path(tmp) / "run", device)
        timer = Split(loop.built.device)
        profiler = cProfile.Profile() if profile else None
        with (patch(agent, timer) if split else contextlib.nullcontext()):
            start, cpu = time.perf_counter(), time.process_time()
            if profiler:
                profiler.enable()
            loop.run(_quiet_console())
            if profiler:
                profiler.disable()
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        writer.close()
        digest = fingerprint(loop)
    out = {"agent": agent, "preset": preset, "env_steps": loop.env_steps, "wall_s": wall, "cpu_s": cpu,
           "steps_per_s": loop.env_steps / wall, "steps_per_cpu_s": loop.env_steps / cpu, "fingerprint": digest}
    if split:
        seconds = dict(timer.seconds)
        seconds["other"] = cpu - sum(v for k, v in seconds.items() if k != "other")
        out["split"] = seconds
    if profiler:
        stream = io.StringIO()
        pstats.Stats(profiler, stream=stream).sort_stats(sort).print_stats(top)
        out["profile"] = stream.getvalue()
    return out


def fingerprint(loop) -> str:
    """A digest of the agent's networks and the metrics rows without their wall-clock fields."""
    from tunekit.experiment.loop import WALL_CLOCK_KEYS

    h = hashlib.sha256()
    state = loop.built.agent.state_dict()
    for key, value in sorted(_tensors(state)):
        h.update(key.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    path = loop.folder.path / "metrics.jsonl"  # none before the first episode ends
    rows = [json.loads(line) for line in path.read_text().splitlines() if line] if path.exists() else []
    for row in rows:
        for key in WALL_CLOCK_KEYS:
            row.pop(key, None)
    h.update(json.dumps(rows, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _tensors(value, prefix: str = ""):
    if isinstance(value, torch.Tensor):
        yield prefix, value
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _tensors(item, f"{prefix}/{key}")
    elif isinstance(value, list | tuple):
        for k, item in enumerate(value):
            yield from _tensors(item, f"{prefix}/{k}")


def table(results: list[dict]) -> str:
    """Env steps/s by wall and by CPU time; each category's CPU seconds and share."""
    lines = ["| agent | preset | env steps | wall s | env steps/s (wall) | env steps/s (CPU) | "
             + " | ".join(f"{c} s (share)" for c in CATEGORIES) + " |",
             "|---|---|---:|---:|---:|---:|" + "---:|" * len(CATEGORIES)]
    for r in results:
        shares = " | ".join(f"{r['split'][c]:.2f} ({r['split'][c] / r['cpu_s']:.0%})" for c in CATEGORIES) if "split" in r else ""
        lines.append(f"| {r['agent']} | {r['preset']} | {r['env_steps']:,} | {r['wall_s']:.1f} | "
                     f"{r['steps_per_s']:,.0f} | {r['steps_per_cpu_s']:,.0f} | {shares} |")
    return "\n".join(lines)


DEFAULT_STEPS = {"td3": 12_800, "ppo": 40_960}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["td3", "ppo"], choices=sorted(RECIPES))
    parser.add_argument("--preset", default="paper-4")
    parser.add_argument("--env-steps", type=int, default=None, help="per agent (default: td3 12,800, ppo 40,960)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--profile", action="store_true", help="also print cProfile's top functions (slower)")
    parser.add_argument("--no-split", action="store_true", help="no timing wrappers (steps/s and fingerprint only)")
    parser.add_argument("--top", type=int, default=30)
    parser.add_argument("--sort", default="tottime", help="cProfile's order (tottime, cumulative)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = []
    for agent in args.agents:
        steps = args.env_steps or DEFAULT_STEPS[agent]
        r = measure(agent, args.preset, steps, args.device, profile=args.profile, split=not args.no_split,
                    top=args.top, sort=args.sort)
        results.append(r)
        print(f"{agent} {args.preset}: {r['env_steps']:,} env steps in {r['wall_s']:.1f} s = {r['steps_per_s']:,.0f}/s, "
              f"fingerprint {r['fingerprint']}", flush=True)
        if "profile" in r:
            print(r["profile"])
    print(table(results))
    if args.json:
        args.json.write_text(json.dumps([{k: v for k, v in r.items() if k != "profile"} for r in results], indent=2))


if __name__ == "__main__":
    main()
