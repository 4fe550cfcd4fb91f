"""Filter evaluations per second: the fast eigen path against the direct batched solve and a numpy loop.

    python benchmarks/bench_response.py [--threads 1] [--dtype float64] [--min-time 0.3]

One evaluation is one filter state's full sweep (S11, S21, S22 at 201 points). States are the
matrices of the presets paper-4 (N = 4), chebyshev-6 (N = 6, coupling screws) and chebyshev-8
(N = 8) at random screw positions, with their resonator loss. Every number in a row is measured in
the same run, so the ratios hold even when other work shares the machine; each timing is the best
of several repeats, on this process's CPU clock by default (``--clock wall`` for elapsed time: with
one thread and an idle machine the two agree; on a shared one the CPU clock leaves out the time
other processes take). The numpy loop (``np.linalg.solve`` per frequency point, one filter after the
other) is timed on a subset of the batch and reported per filter: its cost is linear in the batch.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import torch

from tunekit.filters import CouplingMatrixFilter
from tunekit.filters.response import response

PRESET_OF_ORDER = {4: "paper-4", 6: "chebyshev-6", 8: "chebyshev-8"}


CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
clock = time.process_time


def best_time(fn, min_time: float, repeats: int = 3) -> float:
    """Best time of ``fn()`` over at least ``repeats`` calls and ``min_time`` seconds."""
    fn()
    best, spent, count = float("inf"), 0.0, 0
    while count < repeats or spent < min_time:
        start = clock()
        fn()
        elapsed = clock() - start
        best, spent, count = min(best, elapsed), spent + elapsed, count + 1
    return max(best, 1e-9)


def numpy_loop(matrices: np.ndarray, lam: np.ndarray, loss: float):
    """The textbook way: build A(lam) and solve it, point by point, filter by filter."""
    n, size, _ = matrices.shape
    w = np.eye(size)
    w[0, 0] = w[-1, -1] = 0.0
    r = np.zeros((size, size))
    r[0, 0] = r[-1, -1] = 1.0
    rhs = np.zeros((size, 2), dtype=complex)
    rhs[0, 0] = rhs[-1, 1] = 1.0
    s11 = np.empty((n, len(lam)), dtype=complex)
    s21, s22 = np.empty_like(s11), np.empty_like(s11)
    for i in range(n):
        base = matrices[i] - 1j * r - 1j * loss * w
        for p, x in enumerate(lam):
            sol = np.linalg.solve(base + x * w, rhs)
            s11[i, p] = 1 + 2j * sol[0, 0]
            s21[i, p] = -2j * sol[-1, 0]
            s22[i, p] = 1 + 2j * sol[-1, 1]
    return s11, s21, s22


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the machine is shared; 1 is fairest)")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    parser.add_argument("--orders", type=int, nargs="*", default=[4, 6, 8])
    parser.add_argument("--batches", type=int, nargs="*", default=[1, 64, 1024, 4096])
    parser.add_argument("--min-time", type=float, default=0.3, help="seconds spent per timing at least")
    parser.add_argument("--clock", choices=list(CLOCKS), default="cpu",
                        help="cpu: this process's CPU time (fair on a shared machine, with one thread); wall: elapsed")
    parser.add_argument("--numpy-filters", type=int, default=4, help="filters the numpy loop is timed on")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    global clock
    clock = CLOCKS[args.clock]
    print(f"torch {torch.__version__}, numpy {np.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, torch threads {torch.get_num_threads()}, {args.dtype}, {args.clock} clock, "
          f"load average {os.getloadavg()[0]:.1f}")
    header = (f"{'N':>2} {'batch':>6} | {'fast eval/s':>12} {'direct eval/s':>14} {'numpy eval/s':>13} | "
              f"{'fast/direct':>11} {'fast/numpy':>10} | {'max |fast-direct|':>17}")
    print(header)
    print("-" * len(header))
    for order in args.orders:
        model = CouplingMatrixFilter(preset=PRESET_OF_ORDER[order], dtype=args.dtype)
        lam, loss = model.lam, model.loss
        # numpy cost per filter does not depend on the batch: time it once per order
        units = model.units(torch.arange(args.numpy_filters))
        few = model.matrix(model.sample_screws(args.numpy_filters, torch.Generator().manual_seed(1)), units)
        few_np, lam_np = few.double().numpy(), lam.double().numpy()
        numpy_rate = args.numpy_filters / best_time(lambda: numpy_loop(few_np, lam_np, loss), args.min_time, 2)
        check = numpy_loop(few_np[:1], lam_np, loss)
        ref = response(few[:1].double(), lam.double(), loss, method="direct")
        assert np.abs(check[0] - ref.s11.numpy()).max() < 1e-9, "numpy loop and torch disagree"
        for batch in args.batches:
            units = model.units(torch.arange(batch))
            matrices = model.matrix(model.sample_screws(batch, torch.Generator().manual_seed(0)), units)
            with torch.inference_mode():
                fast = best_time(lambda: response(matrices, lam, loss, method="fast"), args.min_time)
                direct = best_time(lambda: response(matrices, lam, loss, method="direct"), args.min_time, 2)
                a = response(matrices, lam, loss, method="fast")
                b = response(matrices, lam, loss, method="direct")
            error = max((x - y).abs().max().item() for x, y in zip(a, b))
            fast_rate, direct_rate = batch / fast, batch / direct
            print(f"{order:>2} {batch:>6} | {fast_rate:>12,.0f} {direct_rate:>14,.0f} {numpy_rate:>13,.0f} | "
                  f"{fast_rate / direct_rate:>10.1f}x {fast_rate / numpy_rate:>9.0f}x | {error:>17.1e}")
    print(f"(numpy loop timed on {args.numpy_filters} filters per order; 201 points; best of repeats)")


if __name__ == "__main__":
    main()
