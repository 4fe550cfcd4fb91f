"""How long ``tunekit`` takes to answer help and shell completion (the target is under 0.5 s).

    python benchmarks/bench_cli.py               # median of 5 fresh interpreters per command line
    python benchmarks/bench_cli.py --repeats 9

Each row starts a new ``python -m tunekit ...`` process (the way a shell does) and reports the
median and the best wall-clock time, plus whether torch was imported (one more run's ``-X importtime``
output is searched for it). Plugin autoload is on, as for a user: installed plugins' hook modules are imported
for the command list, so a plugin that imports torch at the top of its hook module shows up here.
Run on an idle machine for numbers to quote; on a shared one read the best and the CPU columns.
``--root /path/to/other/checkout`` times another tunekit (the one before a change).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMMAND_LINES = [
    ["--help"],
    ["run", "--help"],
    ["tune", "show", "--help"],
    ["dataset", "sample", "--help"],
    ["response", "--help"],
    ["list", "--help"],
]
COMPLETION = {"_TUNEKIT_COMPLETE": "bash_complete", "COMP_WORDS": "tunekit da", "COMP_CWORD": "1"}


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _time(argv: list[str], env: dict[str, str], root: Path, repeats: int) -> tuple[float, float, float, bool]:
    """(median wall s, best wall s, median CPU s, torch imported) of ``python -m tunekit ARGV``, after one untimed
    run (which writes the bytecode cache where the environment allows it)."""
    times, cpu = [], []
    subprocess.run([sys.executable, "-m", "tunekit", *argv], env=env, cwd=root, capture_output=True)  # untimed warm-up
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), _cpu_s()
        subprocess.run([sys.executable, "-m", "tunekit", *argv], env=env, cwd=root, capture_output=True)
        times.append(time.perf_counter() - start)
        cpu.append(_cpu_s() - start_cpu)
    return statistics.median(times), min(times), statistics.median(cpu), imports_torch(argv, env, root)


def imports_torch(argv: list[str], env: dict[str, str], root: Path) -> bool:
    """Whether ``python -m tunekit ARGV`` imports torch (``-X importtime``)."""
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "tunekit", *argv], env=env, cwd=root,
                         capture_output=True, text=True)
    return any(line.split("|")[-1].strip() == "torch" for line in out.stderr.splitlines())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--root", type=Path, default=ROOT, help="the tunekit checkout to time (default this one)")
    args = parser.parse_args()
    root = args.root.resolve()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], env=env)
    print(f"tunekit at {root}; python startup alone: {time.perf_counter() - start:.3f} s")
    print(f"{'command line':36s} {'median s':>9s} {'best s':>7s} {'CPU s':>6s}  torch imported")
    rows = [(" ".join(argv), argv, env) for argv in COMMAND_LINES]
    rows.append(("<TAB> completion of 'tunekit da'", [], {**env, **COMPLETION}))
    for label, argv, row_env in rows:
        median, best, cpu, imported_torch = _time(argv, row_env, root, args.repeats)
        print(f"{label:36s} {median:9.3f} {best:7.3f} {cpu:6.3f}  {'yes' if imported_torch else 'no'}")


if __name__ == "__main__":
    main()
