"""The figures of issue 24 ("fast where users feel it"), each as a ratio against its reference, all in one run.

    python benchmarks/bench_speed.py                  # every section (about 3.5 minutes on a shared 2-core machine)
    python benchmarks/bench_speed.py --only gym cli   # some of them: gym, cli, physics, sb3, loops

Every ratio's two sides are measured in this process, one after the other, so they hold on a
machine other jobs share (absolute times do not; the load average is printed). One torch thread.

- ``gym``: one ``gymnasium.make("tunekit/CouplingMatrix-paper-4-v0")`` step (physics, observation,
  reward, info; by this process's CPU time, the two gym variants timed in turns) against a plain numpy solve of the same 6 x 6 system over the sweep's 201 points,
  both ways: ``np.linalg.solve`` point by point (``bench_response.numpy_loop``, the issue's
  reference) and one batched ``np.linalg.solve`` over the 201 points; and the same gym step with the
  small-batch paths switched off (``tunekit.filters.response.SMALL_BATCH_STATES = 0``: the physics
  on the torch blocks that serve large batches, and the env's books, dB curve and reward terms in
  torch, not their numpy twins). Then where a step's time goes (``gym_step_parts``).
- ``cli``: ``tunekit list agent``, ``validate --no-build``, ``schema`` and ``plugins`` against
  ``tunekit --help`` (fresh interpreters, best of ``--repeats``; ``bench_cli._time``), and whether
  each imported torch.
- ``physics``: batched ``filter.measure`` at 1,024 envs for N = 4, 8, 12 (paper-4, chebyshev-8,
  cavity-12; float32 as the env runs it), evaluations/s, the fast path's estimated FLOP/s and its
  fraction of one core's float32 GEMM rate (torch ``mm`` of 1024 x 1024, one thread: the practical
  peak), plus the FLOPs a direct complex LU solve per point would need (what the fast path avoids).
- ``sb3``: stable-baselines3 PPO env steps/s on the gymnasium env (``model.learn``), against the
  bare gym step rate; skipped where stable-baselines3 is not installed.
- ``loops``: the TD3 and PPO training loops of ``tunekit run`` at 256 envs on paper-4
  (``bench_loops``: TD3 on the quick start's recipe, PPO on ``recipes/agents/ppo.toml`` with the same
  complex-S11 observation, no periodic tests), env steps/s (wall and CPU time) and the share of the
  loop's CPU time in the network (forward, backward, optimiser), the physics (``TuningEnv.step``:
  ``filter.measure``, the env's books, observation and reward terms) and the rest (replay buffer or
  rollout storage, the loop's records and logs, Python between them); ``--loops-presets`` adds
  presets (e.g. chebyshev-6), ``--loops-device cuda`` runs them on a GPU.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

for _threads in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core each side, numpy too
    os.environ.setdefault(_threads, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_cli import imports_torch  # noqa: E402
from bench_env import _rate  # noqa: E402
from bench_response import numpy_loop  # noqa: E402

ROOT = HERE.parent
SECTIONS = ("gym", "cli", "physics", "sb3", "loops")
LOOP_STEPS = {"td3": 5_120, "ppo": 20_480}  # TD3: 16 of its 20 vector steps pay 64 updates each; PPO: 5 iterations
PHYSICS_PRESETS = {4: "paper-4", 8: "chebyshev-8", 12: "cavity-12"}


def best_seconds(fn, repeats: int = 5, min_time: float = 0.5) -> float:
    """Best wall time of one ``fn()`` over at least ``repeats`` calls and ``min_time`` seconds."""
    fn()
    best, spent, count = float("inf"), 0.0, 0
    while count < repeats or spent < min_time:
        start = time.perf_counter()
        fn()
        elapsed = time.perf_counter() - start
        best, spent, count = min(best, elapsed), spent + elapsed, count + 1
    return best


def gym_env():
    """``gymnasium.make("tunekit/CouplingMatrix-paper-4-v0")``, reset, and a stepping function of ``steps`` random steps."""
    import gymnasium

    import tunekit.env  # noqa: F401  (registers the ids)

    env = gymnasium.make("tunekit/CouplingMatrix-paper-4-v0")
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(256, 4)).astype(np.float32)

    def run(steps: int) -> None:
        for k in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[k % 256])
            if terminated or truncated:
                env.reset()

    return env, run


def interleaved(variants: dict, rounds: int = 8, steps: int = 150) -> dict[str, tuple[float, float]]:
    """Best (wall, CPU) seconds per step of each ``variants[name]() -> run`` setting, timed in turns.

    Taking turns, round after round, exposes both variants to the same load; the CPU-time figure
    leaves out the time other processes took from this one.
    """
    best = {name: (float("inf"), float("inf")) for name in variants}
    for _ in range(rounds):
        for name, prepare in variants.items():
            run = prepare()
            run(10)
            start, cpu = time.perf_counter(), time.process_time()
            run(steps)
            wall, cpu = (time.perf_counter() - start) / steps, (time.process_time() - cpu) / steps
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu))
    return best


def section_gym() -> None:
    from tunekit.filters import response as module

    env, run = gym_env()
    saved = module.SMALL_BATCH_STATES

    def small():
        module.SMALL_BATCH_STATES = saved
        return run

    def off():
        module.SMALL_BATCH_STATES = 0
        return run

    try:
        steps = interleaved({"small": small, "off": off})
    finally:
        module.SMALL_BATCH_STATES = saved
    core = env.unwrapped.core
    model = core.filter
    matrix = model.matrix(core.screws, core.units)[0].double().numpy()
    lam = model.lam.double().numpy()
    loss = float(model.loss)
    size = matrix.shape[0]
    w = np.eye(size)
    w[0, 0] = w[-1, -1] = 0.0
    r = np.zeros((size, size))
    r[0, 0] = r[-1, -1] = 1.0
    a = (matrix - 1j * r - 1j * loss * w)[None] + lam[:, None, None] * w[None]  # (201, 6, 6)
    rhs = np.zeros((len(lam), size, 2), dtype=complex)
    rhs[:, 0, 0] = rhs[:, -1, 1] = 1.0
    loop, batched = (lambda: numpy_loop(matrix[None], lam, loss)), (lambda: np.linalg.solve(a, rhs))
    wall_loop, wall_batched = best_seconds(loop, repeats=20), best_seconds(batched, repeats=20)
    cpu_loop, cpu_batched = _cpu_best(loop), _cpu_best(batched)
    (wall, cpu), (wall_off, cpu_off) = steps["small"], steps["off"]
    print("## one gymnasium step, paper-4 (target: <= 1x a numpy solve)")
    print("| what | ms (wall) | ms (CPU) | gym step / this (CPU) |")
    print("|---|---:|---:|---:|")
    print(f"| gym step (small-batch path) | {1e3 * wall:.3f} | {1e3 * cpu:.3f} | 1.00 |")
    print(f"| gym step, small-batch paths off (SMALL_BATCH_STATES = 0: torch everywhere) | {1e3 * wall_off:.3f} | "
          f"{1e3 * cpu_off:.3f} | {cpu / cpu_off:.2f} |")
    print(f"| numpy solve point by point, 201 x np.linalg.solve(6 x 6) | {1e3 * wall_loop:.3f} | "
          f"{1e3 * cpu_loop:.3f} | {cpu / cpu_loop:.2f} |")
    print(f"| numpy solve batched, np.linalg.solve((201, 6, 6)) | {1e3 * wall_batched:.3f} | "
          f"{1e3 * cpu_batched:.3f} | {cpu / cpu_batched:.2f} |")
    print(f"gym steps/s by CPU time: {1 / cpu:,.0f} (small-batch path), {1 / cpu_off:,.0f} (off); the two gym rows "
          "were timed in turns, best of 8 rounds of 150 steps")
    print()
    gym_step_parts(env, cpu)


def gym_step_parts(env, step_cpu: float) -> None:
    """Where one small-batch gym step's CPU time goes: its parts timed alone on the env's state."""
    from tunekit.env.tuning_env import _MeasuredSweep
    from tunekit.filters.response import response, small_batches
    from tunekit.rewards.base import Transition

    core = env.unwrapped.core
    model, units, screws = core.filter, core.units, core.screws.clone()
    with small_batches():
        matrix = model.matrix(screws, units)
        raw = model.measure(screws, units)

        def fresh():
            return _MeasuredSweep(raw.frequencies_mhz, raw.s11, raw.s21, raw.s22)

        sweep, worst, margin = core._measure(screws, units)
        hits = torch.zeros_like(screws, dtype=torch.bool)

        def transition(after):
            return Transition(before=core._sweep, after=after, spec=core.spec, screws_before=screws, screws_after=screws,
                              limit_hits=hits, success=margin >= 0, actions=screws, passband_index=core._passband_index,
                              worst_return_loss_before_db=worst, worst_return_loss_after_db=worst)

        terms = {name: term for name, (_, term) in core.rewards.items()}
        parts = {
            "filter.measure (coupling matrix, response, finiteness checks)": lambda: model.measure(screws, units),
            "  of it: response(), the numpy twin of the fast path": lambda: response(matrix, model.lam, model.loss),
            "dB curve of the new sweep (once, for the spec, rewards and info)": lambda: fresh().s11_db(),
            **{f"reward term {name} (the new sweep's share)": (lambda term: lambda: term(transition(fresh())))(term)
               for name, term in terms.items()},
            "policy features (observation)": lambda: core.observation(sweep, screws),
        }
        rows = {label: _cpu_per_call(fn) for label, fn in parts.items()}
    print("## where a gym step goes (small-batch path; each part timed alone, CPU time per call, best of 7 x 100 calls)")
    print("| part | ms (CPU) | share of the step |")
    print("|---|---:|---:|")
    top_level = 0.0
    for label, seconds in rows.items():
        if not label.startswith("  "):
            top_level += seconds
        print(f"| {label} | {1e3 * seconds:.3f} | {seconds / step_cpu:.0%} |")
    rest = step_cpu - top_level
    print(f"| the rest (actions, screws, episode books, gymnasium wrappers, numpy conversion) | {1e3 * rest:.3f} | "
          f"{rest / step_cpu:.0%} |")
    print("(timed alone the parts run warmer than inside a step: the rest row also holds the difference)")
    print()


def _cpu_per_call(fn, calls: int = 100, rounds: int = 7) -> float:
    """CPU seconds per ``fn()`` call, the best of ``rounds`` runs of ``calls`` calls."""
    fn()
    best = float("inf")
    for _ in range(rounds):
        start = time.process_time()
        for _ in range(calls):
            fn()
        best = min(best, (time.process_time() - start) / calls)
    return best


def _cpu_best(fn, repeats: int = 20) -> float:
    """Best CPU seconds of one ``fn()`` (this process's time: robust to other load)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        fn()
        best = min(best, time.process_time() - start)
    return max(best, 1e-9)


def section_cli(repeats: int) -> None:
    import subprocess

    # as on a user's machine: bytecode cached after the first run (pip compiles an installed wheel; an
    # editable install writes __pycache__ on first import), not compiled afresh on every command because
    # this environment sets PYTHONDONTWRITEBYTECODE; the untimed first round writes it
    env = {key: value for key, value in os.environ.items() if key != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    rows = [["--help"], ["list", "agent"], ["validate", "recipes/quickstart.toml", "--no-build"], ["schema"], ["plugins"],
            ["validate", "recipes/quickstart.toml"]]

    def once(argv: list[str]) -> float:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "tunekit", *argv], env=env, cwd=ROOT, capture_output=True)
        return time.perf_counter() - start

    for argv in rows:
        once(argv)
    times: dict[str, list[float]] = {" ".join(argv): [] for argv in rows}
    for _ in range(repeats):  # in turns, round after round, so a burst of load hits every command alike
        for argv in rows:
            times[" ".join(argv)].append(once(argv))
    torch_imported = {" ".join(argv): imports_torch(argv, env, ROOT) for argv in rows}
    help_best = min(times["--help"])
    print(f"## command line (target: <= 2x `tunekit --help`; best of {repeats} fresh interpreters per command, "
          "the commands timed in turns)")
    print("| command | best s | median s | / --help (best) | torch imported |")
    print("|---|---:|---:|---:|---|")
    for label, seconds in times.items():
        print(f"| tunekit {label} | {min(seconds):.3f} | {float(np.median(seconds)):.3f} | {min(seconds) / help_best:.2f} | "
              f"{'yes' if torch_imported[label] else 'no'} |")
    print()


def fast_path_flops(order: int, points: int) -> float:
    """Estimated floating-point operations of one state's fast-path response (``response._fast_block``).

    A symmetric eigendecomposition of N x N (about 9 N^3), the port couplings (8 N^2), the pole
    weights (about 10 N^2), the rational terms (4 N P), the (5, N+2) @ (N+2, 2P) product
    (20 (N+2) P) and the closing 2 x 2 algebra (about 30 P).
    """
    return 9 * order ** 3 + 18 * order ** 2 + 4 * order * points + 20 * (order + 2) * points + 30 * points


def direct_solve_flops(order: int, points: int) -> float:
    """FLOPs of a complex LU solve of the (N+2) x (N+2) system with two right-hand sides at every point."""
    k = order + 2
    return points * (8 / 3 * k ** 3 + 16 * k * k)


def gemm_flops_per_s() -> float:
    """One thread's float32 GEMM rate (1024 x 1024 @ 1024 x 1024), the practical peak of a core."""
    a = torch.randn(1024, 1024)
    b = torch.randn(1024, 1024)
    return 2 * 1024 ** 3 / best_seconds(lambda: a @ b, repeats=5)


def section_physics(num_envs: int) -> None:
    from tunekit.filters import CouplingMatrixFilter

    peak = gemm_flops_per_s()
    print(f"## batched physics, {num_envs} envs, float32 (one-thread float32 GEMM: {peak / 1e9:.1f} GFLOP/s)")
    print("| N | preset | evals/s | fast-path GFLOP/s | fraction of GEMM | direct-solve FLOPs / fast-path FLOPs |")
    print("|---:|---|---:|---:|---:|---:|")
    for order, preset in PHYSICS_PRESETS.items():
        model = CouplingMatrixFilter(preset=preset)
        units = model.units(torch.arange(num_envs))
        screws = model.sample_screws(num_envs, torch.Generator().manual_seed(0))
        with torch.inference_mode():
            seconds = best_seconds(lambda: model.measure(screws, units), repeats=3, min_time=1.0)
        rate = num_envs / seconds
        points = int(model.lam.numel())
        flops = fast_path_flops(order, points)
        print(f"| {order} | {preset} | {rate:,.0f} | {rate * flops / 1e9:.2f} | {rate * flops / peak:.3f} | "
              f"{direct_solve_flops(order, points) / flops:.1f} |")
    print("(the large-batch physics is the implementation as it was: reference and measurement are the same code, "
          "so no speed-up is claimed here)")
    print()


class _StillEnv:
    """A gymnasium env with the tunekit env's spaces whose step costs nothing: SB3's own ceiling."""

    def __new__(cls, like, episode_steps: int):
        import gymnasium

        class Still(gymnasium.Env):
            observation_space, action_space = like.observation_space, like.action_space

            def __init__(self):
                self.t, self.obs = 0, np.zeros(like.observation_space.shape, dtype=like.observation_space.dtype)

            def reset(self, *, seed=None, options=None):
                self.t = 0
                return self.obs, {}

            def step(self, action):
                self.t += 1
                return self.obs, 0.0, False, self.t >= episode_steps, {}

        return Still()


def _sb3_rate(env, steps: int) -> float:
    """SB3 PPO env steps/s over ``steps`` (after a warm-up rollout), its logger writing nowhere."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    model = PPO("MlpPolicy", env, n_steps=512, batch_size=64, n_epochs=4, seed=0, device="cpu", verbose=0)
    model.set_logger(Logger(folder=None, output_formats=[]))  # no SB3-<date> folder in /tmp per run
    model.learn(512)  # warm-up: first rollout and update
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def section_sb3(steps: int) -> None:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print("## stable-baselines3 PPO: skipped (stable-baselines3 is not installed: pip install stable-baselines3)")
        print()
        return
    import gymnasium

    import tunekit.env  # noqa: F401

    step_s = interleaved({"gym": lambda: gym_env()[1]}, rounds=3)["gym"][0]
    env = gymnasium.make("tunekit/CouplingMatrix-paper-4-v0")
    still = _StillEnv(env, episode_steps=env.spec.max_episode_steps or 100)
    rates = {"tunekit": _sb3_rate(env, steps), "still": _sb3_rate(still, steps)}
    print("## stable-baselines3 PPO on the gymnasium env (target: >= 1,000 env steps/s)")
    print("| what | env steps/s | / SB3's ceiling (the same PPO on an env whose step costs nothing) |")
    print("|---|---:|---:|")
    print(f"| PPO('MlpPolicy', n_steps=512, batch_size=64, n_epochs=4).learn({steps}) on paper-4 | "
          f"{rates['tunekit']:,.0f} | {rates['tunekit'] / rates['still']:.2f} |")
    print(f"| the same PPO on an env with paper-4's spaces and a free step (SB3's own ceiling here) | "
          f"{rates['still']:,.0f} | 1.00 |")
    print(f"| bare gym step loop, no learner | {1 / step_s:,.0f} | |")
    print()


def section_loops(presets: list[str], device: str) -> None:
    import bench_loops

    print("## training loops at 256 envs (TD3: quick start recipe; PPO: recipes/agents/ppo.toml, complex S11; "
          "no periodic tests)")
    print("| agent | preset | env steps | env steps/s (wall) | env steps/s (CPU) | network | physics | other |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    results = []
    for preset in presets:
        for agent, steps in LOOP_STEPS.items():
            r = bench_loops.measure(agent, preset, steps, device)
            results.append(r)
            split, cpu = r["split"], r["cpu_s"]
            physics = split["physics"] + split["env"] + split["obs/reward"]
            other = split["storage"] + split["other"]
            print(f"| {agent} | {preset} | {r['env_steps']:,} | {r['steps_per_s']:,.0f} | {r['steps_per_cpu_s']:,.0f} | "
                  f"{split['network'] / cpu:.0%} | {physics / cpu:.0%} | {other / cpu:.0%} |", flush=True)
    print()
    print("in detail (CPU seconds; physics = filter.measure, env = the rest of TuningEnv.step, storage = replay "
          "buffer or rollout storage):")
    print(bench_loops.table(results))
    print()


class _Tee:
    """stdout that also keeps what was written (the ``--json`` record of the printed tables)."""

    def __init__(self, out):
        self.out, self.parts = out, []

    def write(self, text: str) -> int:
        self.parts.append(text)
        return self.out.write(text)

    def flush(self) -> None:
        self.out.flush()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--repeats", type=int, default=5, help="fresh interpreters per command line (cli)")
    parser.add_argument("--num-envs", type=int, default=1024, help="batch of the physics section")
    parser.add_argument("--sb3-steps", type=int, default=4096, help="env steps SB3 PPO is timed over")
    parser.add_argument("--loops-presets", nargs="+", default=["paper-4"], help="presets of the loops section")
    parser.add_argument("--loops-device", default="cpu", help="torch device of the loops section (cpu, cuda)")
    parser.add_argument("--json", type=Path, help="also write the printed sections here (docs/speed.md renders them)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    tee = _Tee(sys.stdout)
    sys.stdout = tee
    try:
        print(f"tunekit speed figures: torch {torch.__version__}, numpy {np.__version__}, {os.cpu_count()} CPUs "
              f"({platform.processor() or platform.machine()}), one torch thread, load average "
              f"{os.getloadavg()[0]:.1f}")
        print()
        with torch.inference_mode(False):
            if "gym" in args.only:
                section_gym()
            if "cli" in args.only:
                section_cli(args.repeats)
            if "physics" in args.only:
                section_physics(args.num_envs)
            if "sb3" in args.only:
                section_sb3(args.sb3_steps)
            if "loops" in args.only:
                section_loops(args.loops_presets, args.loops_device)
    finally:
        sys.stdout = tee.out
    if args.json:
        import json
        import shlex

        text = "".join(tee.parts)
        head, *sections = text.split("\n## ")
        record = {"command": "python benchmarks/bench_speed.py " + shlex.join(sys.argv[1:]), "header": head.strip(),
                  "sections": ["## " + section.strip() for section in sections]}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")

if __name__ == "__main__":
    main()
