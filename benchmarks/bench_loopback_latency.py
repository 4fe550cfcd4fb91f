"""Round-trip latency per tuning step on the loopback bench, and where the time goes.

    python benchmarks/bench_loopback_latency.py [--steps 200] [--in-process] [--json out.json]

Starts ``tunekit bench serve`` in a subprocess (so the simulated instruments do not share the
client's interpreter lock, as real ones would not), connects a ``Bench`` to it exactly as to
hardware (PyVISA raw socket, pyserial socket://) and times, per step:

- ``measure``: the whole VNA measurement, split into ``sweep`` (``INIT:IMM;*OPC?`` round trip,
  including the server simulating the filter), ``transfer`` (two REAL,32 blocks, S11 and S21) and
  ``errors`` (``SYST:ERR?``);
- ``move``: the whole robot move, split into ``positions`` (the ``?`` status read before it),
  ``motion`` (G-code line until the status poll says Idle; the fake robot moves at 7200 deg/s, so a
  0.25-unit = 45-degree step takes 6.25 ms of simulated motion) and ``move_record`` (journal);
- ``measure_record`` and ``touchstone``: the measurement's journal record (flush, fsync or not) and
  its Touchstone snapshot (scikit-rf), both inside ``measure``;
- ``step``: all of it, as ``BenchFilterModel.measure`` does it for an environment step.

It then repeats the bare VNA measurement with Nagle left on, with REAL,64, and with the sweep
computed in the client process, to show what each choice costs. Bounded: ``--steps`` steps of at
most a few tens of ms, the server stops by itself after two minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", "1")


def stats(values: list[float]) -> dict[str, float]:
    ms = sorted(v * 1e3 for v in values)
    return {"median_ms": statistics.median(ms), "p90_ms": ms[int(0.9 * (len(ms) - 1))], "mean_ms": statistics.fmean(ms)}


def serve(in_process: bool, folder: Path):
    """Start the loopback bench; returns (bench table, stopper)."""
    import tomllib

    if in_process:
        from tunekit.hardware.loopback import LoopbackBench

        loop = LoopbackBench(preset="easy-2", unit_seed=0, start=[-1.0, 1.0], lifetime_s=120).start()
        return loop.bench_table(), loop.stop
    path = folder / "bench.toml"
    process = subprocess.Popen([sys.executable, "-m", "tunekit.cli", "bench", "serve", "--write", str(path), "--lifetime", "120"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    end = time.monotonic() + 60
    while not path.exists() or "[hardware.robot]" not in path.read_text():
        if process.poll() is not None or time.monotonic() > end:
            process.kill()
            raise SystemExit(f"tunekit bench serve did not start: {process.stderr.read().decode()[-2000:]}")
        time.sleep(0.05)
    table = tomllib.loads(path.read_text())["hardware"]

    def stop():
        process.terminate()
        try:
            process.wait(5)
        except subprocess.TimeoutExpired:
            process.kill()

    return table, stop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--in-process", action="store_true", help="servers in this process (shares the GIL)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()

    import torch

    import tunekit.hardware.loopback  # noqa: F401  (its import cost stays outside the timings)
    from tunekit.plugins import registry

    torch.set_num_threads(1)
    folder = Path(tempfile.mkdtemp(prefix="tunekit-latency-"))
    table, stop = serve(args.in_process, folder)
    results: dict[str, dict] = {}
    try:
        table = dict(table)
        table.pop("kind")
        table["journal"] = str(folder / "journal")
        bench = registry("hardware").get("bench").build(table)
        bench.resolve_spec()
        bench.connect()
        model = bench.filter_model(reset_to="current")
        units = model.units([0])
        here = torch.as_tensor(bench.last_positions()[None], dtype=model.dtype)
        model.measure(here, units)  # anchor, warm up
        rng = np.random.default_rng(0)
        for fsync in (True, False):
            bench.journal.fsync = fsync
            rows = {k: [] for k in ("step", "measure", "sweep", "transfer", "errors", "measure_record", "touchstone",
                                    "move", "positions", "motion", "move_record")}
            for _ in range(args.steps):
                delta = rng.choice([-0.25, 0.25], size=model.num_screws)
                target = torch.as_tensor(model.env_positions() + delta, dtype=model.dtype)[None]
                if torch.any(target.abs() > 2.5):  # stay in the middle of the range
                    target = torch.as_tensor(model.env_positions() - delta, dtype=model.dtype)[None]
                t0 = time.perf_counter()
                model.measure(target, units)
                rows["step"].append(time.perf_counter() - t0)
                timings = model.last_sweep.timings_s
                rows["measure"].append(bench.timings_s["measure"])
                for key in ("sweep", "transfer", "errors"):
                    rows[key].append(timings[key])
                rows["move"].append(bench.timings_s["move"])
                rows["positions"].append(bench.timings_s["positions"])
                rows["motion"].append(bench.timings_s["robot"])
                rows["move_record"].append(bench.timings_s["move_record"])
                rows["measure_record"].append(bench.journal.timings_s["record"])
                rows["touchstone"].append(bench.journal.timings_s["touchstone"])
            results["step fsync" if fsync else "step no-fsync"] = {k: stats(v) for k, v in rows.items()}

        # the bare VNA measurement under different choices
        vna = bench.vna
        for label, setup in (("REAL,32 nodelay", None), ("REAL,32 Nagle on", "nagle"), ("REAL,64 nodelay", "real64")):
            if setup == "nagle":
                vna._socket().setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 0)
            if setup == "real64":
                vna._socket().setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                vna.bits = 64
                vna.reconnect()
            samples = []
            for _ in range(max(20, args.steps // 2)):
                t0 = time.perf_counter()
                vna.measure()
                samples.append(time.perf_counter() - t0)
            results[f"vna {label}"] = stats(samples)
        bench.close()
    finally:
        stop()

    # the simulation inside the VNA's sweep, measured here on its own
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    sim = CouplingMatrixFilter(preset="easy-2", dtype="float64")
    u = sim.units(torch.tensor([0]))
    z = torch.zeros(1, sim.num_screws, dtype=torch.float64)
    for _ in range(10):
        sim.measure(z, u)
    samples = []
    for _ in range(200):
        t0 = time.perf_counter()
        sim.measure(z, u)
        samples.append(time.perf_counter() - t0)
    results["server: simulate one sweep (easy-2, 101 points)"] = stats(samples)

    mode = "in-process" if args.in_process else "server in a subprocess"
    print(f"loopback bench latency, {args.steps} steps, {mode}, {os.cpu_count()} CPUs, torch threads 1\n")
    print(f"| {'what':<44} | fsync: median ms | p90 ms | no fsync: median ms | p90 ms |")
    print(f"|{'-' * 46}|-----------------:|-------:|--------------------:|-------:|")
    on, off = results["step fsync"], results["step no-fsync"]
    for key in on:
        print(f"| {'step: ' + key:<44} | {on[key]['median_ms']:16.2f} | {on[key]['p90_ms']:6.2f} "
              f"| {off[key]['median_ms']:19.2f} | {off[key]['p90_ms']:6.2f} |")
    print()
    print(f"| {'what':<48} | median ms | p90 ms |")
    print(f"|{'-' * 50}|----------:|-------:|")
    for key, value in results.items():
        if not key.startswith("step"):
            print(f"| {key:<48} | {value['median_ms']:9.2f} | {value['p90_ms']:6.2f} |")
    if args.json:
        args.json.write_text(json.dumps({"mode": mode, "steps": args.steps, **results}, indent=2))


if __name__ == "__main__":
    main()
