"""Environment throughput: env steps per second (physics + observation + reward), batched and gymnasium.

    python benchmarks/bench_env.py                       # paper-4 at 1, 64, 1024, 4096 envs
    python benchmarks/bench_env.py --num-envs 1024 --seconds 5 --threads 0   # torch's own thread count

Columns: ``physics`` is ``filter.measure`` alone on the same screws (the floor the env cannot beat);
``env`` is ``TuningEnv.step`` with the paper's MDP (20 PCA features; goal + limit + 10 * direction),
random actions, auto-reset included; the last row is the same preset stepped through the gymnasium
single env in a Python loop, the way a stable-baselines3 user drives it (one env per step). Each rate
is given by the wall clock and by the process's CPU time (on a shared machine, read the one-thread
CPU-time rate as what an idle core does).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import torch

from tunekit.env import build_env
from tunekit.env.gym import TuningGymEnv


def _rate(fn, steps_per_call: int, seconds: float, warmup: int = 3, device: str = "cpu") -> tuple[float, float]:
    """Steps per second by the wall clock and by this process's CPU time (a CUDA device synchronised
    before the clock starts and before it is read, so queued kernels count).

    On a machine other jobs share, the wall clock counts the time the scheduler gave to them; with
    one torch thread the CPU-time rate is what an idle core would do.
    """
    sync = torch.cuda.synchronize if str(device).startswith("cuda") else (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    calls, start, cpu_start = 0, time.perf_counter(), time.process_time()
    while True:
        fn()
        calls += 1
        if calls >= 3 and time.perf_counter() - start >= seconds:
            sync()
            elapsed = time.perf_counter() - start
            cpu = max(time.process_time() - cpu_start, 1e-9)
            return calls * steps_per_call / elapsed, calls * steps_per_call / cpu


def bench_batched(preset: str, num_envs: int, seconds: float, device: str,
                  filter_params: dict | None = None) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((wall, CPU) evals/s of filter.measure, (wall, CPU) env steps/s of TuningEnv.step)`` at ``num_envs``."""
    env = build_env(preset=preset, filter_params=filter_params, num_envs=num_envs, device=device, seed=0)
    gen = torch.Generator().manual_seed(0)
    actions = [(torch.rand(num_envs, env.num_actions, generator=gen) * 2 - 1).to(device) for _ in range(16)]
    k = [0]

    def env_step():
        env.step(actions[k[0] % 16])
        k[0] += 1

    screws, units = env.screws.clone(), env.units

    def physics():
        env.filter.measure(screws, units)

    with torch.inference_mode():
        physics_rate = _rate(physics, num_envs, seconds, device=device)
        env_rate = _rate(env_step, num_envs, seconds, device=device)
    return physics_rate, env_rate


def bench_gym(preset: str, seconds: float) -> tuple[float, float]:
    env = TuningGymEnv(preset=preset, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(256, env.action_space.shape[0])).astype(np.float32)
    k = [0]

    def step():
        _, _, terminated, truncated, _ = env.step(actions[k[0] % 256])
        k[0] += 1
        if terminated or truncated:
            env.reset()

    with torch.inference_mode():
        return _rate(step, 1, seconds, warmup=20)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="paper-4")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--seconds", type=float, default=2.0, help="timed seconds per row")
    parser.add_argument(
        "--threads", type=int, default=1,
        help="torch intra-op threads; 1 (the default, as [train] torch_threads) avoids oversubscription, 0 keeps torch's",
    )
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(
        f"tunekit env benchmark: preset {args.preset}, device {args.device}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    print()
    print("| num_envs | physics steps/s (wall / CPU time) | env steps/s (wall / CPU time) | env ms/step (wall) |")
    print("|---:|---:|---:|---:|")
    for n in args.num_envs:
        (p_wall, p_cpu), (e_wall, e_cpu) = bench_batched(args.preset, n, args.seconds, args.device)
        print(f"| {n} | {p_wall:,.0f} / {p_cpu:,.0f} | {e_wall:,.0f} / {e_cpu:,.0f} | {1000 * n / e_wall:.2f} |", flush=True)
    g_wall, g_cpu = bench_gym(args.preset, args.seconds)
    print(f"| 1, gymnasium single env in a Python loop | | {g_wall:,.0f} / {g_cpu:,.0f} | {1000 / g_wall:.2f} |")


if __name__ == "__main__":
    main()
