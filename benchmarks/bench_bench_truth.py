"""Bench truth: dropped moves and false "tuned" verdicts of ``tunekit apply`` on the loopback bench.

    python benchmarks/bench_bench_truth.py [--units 3] [--presets easy-2,paper-4,...] [--json out.json]
    python benchmarks/bench_bench_truth.py --run RUN_DIR --presets paper-4   # a trained policy instead

For every preset (and its screw options: chebyshev-6 and cavity-12 with coupling screws, 11 and 23
screws, on several GRBL controllers) and every VNA persona (R&S with REAL,32 traces, the Keysight
ENA and PNA), ``--units`` held-out units are put on the loopback bench at ``z* + N(0, sigma)`` (sigma 0.6 screw units) and
tuned by ``tunekit apply`` (coordinate search, or the policy of ``--run``). Counted against the
loopback's own truth, not the bench's word:

- **dropped moves**: a step whose screw move, as the robot's read-back shows it, differs from the
  move the env asked for (after its limit rule) by more than twice the robot's resolution without
  a soft limit having cut it; per 1,000 steps (target 0);
- **false tuned**: a verdict of ``tuned`` or ``marginal`` (the spec met) where the simulator itself,
  in float64 on the commanded grid at the robot's final positions, fails the spec (target 0);
- the **margin** of tuned units (the verification sweep's), min / median / max, against the guard band.

Bounded: each apply stops at its step budget; the loopback servers stop by themselves.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", "1")

PRESETS = {
    "easy-2": {},
    "paper-4": {},
    "chebyshev-6": {"coupling_screws": True},
    "cavity-12": {"coupling_screws": True},
}
PERSONAS = [("rohde-schwarz", 32), ("keysight-ena", 64), ("keysight-pna", 32)]
FAST_VNA = {"timeout_s": 2.0, "sweep_timeout_s": 5.0}


def classical_run(root: Path, preset: str, options: dict, budget: int) -> Path:
    from tunekit.plugins import get_plugins
    from tunekit.recipe import recipe_from_dict
    from tunekit.runfolder import RunFolder

    recipe = recipe_from_dict({
        "name": f"truth-{preset}", "seed": 1,
        "filter": {"kind": "coupling-matrix", "preset": preset, "dtype": "float64", **options},
        "observation": {"kind": "s11-db"}, "agent": {"kind": "coordinate-search", "objective": "worst"},
        "env": {"max_steps": budget},
    })
    folder = RunFolder.create(f"truth-{preset}", root=root, out=root / f"truth-{preset}")
    folder.start(recipe, get_plugins().versions(), "cpu")
    return folder.path


def one_apply(run_dir: Path, model, preset: str, unit: int, sigma: float, persona: str, bits: int, folder: Path,
              margin_db: float, layout: str = "auto", fixture: tuple[float, float] | None = None) -> dict:
    import io

    import tomli_w
    import torch
    from rich.console import Console

    from tunekit.procedures.apply import apply
    from tunekit.hardware.loopback import LoopbackBench

    units = model.units(torch.tensor([unit]))
    tuned = model.tuned_screws(units)[0].numpy()
    rng = np.random.default_rng(10_000 + unit)
    low, high = model.screw_low.numpy(), model.screw_high.numpy()
    if sigma > 0:
        start = np.clip(tuned + sigma * rng.standard_normal(tuned.shape), low, high)
    else:  # the paper's protocol: uniform over the screw range
        start = low + (high - low) * rng.random(tuned.shape)
    with LoopbackBench(filter_model=model, unit_seed=unit, start=start, persona=persona, lifetime_s=1200,
                       robot_layout=layout) as loop:
        table = loop.bench_table(vna={**FAST_VNA, "bits": bits}, fsync=False)
        if fixture is not None:  # the loopback's fixture, declared in the bench file as measured
            loop.unit.fixture = fixture
            table["fixture"] = {"port_phase_deg": fixture[0], "cable_delay_ns": fixture[1], "source": "loopback"}
        for key in ("passband_mhz", "return_loss_db"):
            table.pop(key)
        bench_file = folder / f"bench-{unit}.toml"
        bench_file.write_text(tomli_w.dumps({"hardware": table}))
        started = time.perf_counter()
        quiet = Console(file=io.StringIO())
        result = apply(run_dir, bench_file, out=folder / f"apply-{unit}", margin_db=margin_db, live=False, console=quiet)
        seconds = time.perf_counter() - started
        screws = loop.screws()
        truth = float(model.spec.margin_db(model.measure(torch.as_tensor(screws[None]), units))[0])
        resolution = 2 * (0.001 / float(table["robot"].get("units_per_screw", 180.0))) + 1e-6
    dropped = 0
    for row in result.report["history"]:
        gap = np.abs(np.asarray(row["applied"]) - np.asarray(row["requested"]))
        dropped += int(np.any((gap > resolution) & ~np.asarray(row["limited"], dtype=bool)))
    passed_verdict = result.status in ("tuned", "marginal")
    return {"preset": preset, "layout": layout, "persona": persona, "bits": bits, "unit": unit, "status": result.status,
            "steps": result.steps, "seconds": seconds, "verified_margin_db": result.margin_db, "true_margin_db": truth,
            "false_tuned": bool(passed_verdict and truth < -1e-6), "missed_tuned": bool(not passed_verdict and truth >= margin_db),
            "dropped_steps": dropped}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--units", type=int, default=3, help="held-out units per preset and persona")
    parser.add_argument("--first-unit", type=int, default=100_000, help="first held-out unit seed")
    parser.add_argument("--presets", default=",".join(PRESETS), help="comma-separated presets")
    parser.add_argument("--sigma", type=float, default=0.6, help="start spread around z*, screw units (0: uniform random starts)")
    parser.add_argument("--budget", type=int, default=300, help="step budget per unit (classical tuner)")
    parser.add_argument("--margin-db", type=float, default=0.5, help="apply's guard band, dB")
    parser.add_argument("--robot-layout", default="auto", choices=["auto", "single", "controllers", "gantry"],
                        help="the loopback robot: auto (one GRBL up to 6 screws, several above), or a gantry")
    parser.add_argument("--fixture", help="PHASE_DEG,DELAY_NS: a fixture on both loopback ports, declared in the "
                        "bench file (for a policy trained behind one, e.g. recipes/bench-like/td3.toml: 30,2.5)")
    parser.add_argument("--run", help="a trained run folder to apply instead of coordinate search (one preset)")
    parser.add_argument("--json", help="write the rows and the summary here")
    args = parser.parse_args(argv)

    import torch

    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    torch.set_num_threads(1)
    fixture = None if not args.fixture else tuple(float(v) for v in args.fixture.split(","))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for preset in args.presets.split(","):
            options = PRESETS.get(preset, {})
            model = CouplingMatrixFilter(preset=preset, dtype="float64", **options)
            run_dir = Path(args.run) if args.run else classical_run(root, preset, options, args.budget)
            for persona, bits in PERSONAS:
                for unit in range(args.first_unit, args.first_unit + args.units):
                    folder = root / preset / persona
                    folder.mkdir(parents=True, exist_ok=True)
                    row = one_apply(run_dir, model, preset, unit, args.sigma, persona, bits, folder, args.margin_db,
                                    args.robot_layout, fixture)
                    rows.append(row)
                    print(f"{preset:12s} {args.robot_layout:11s} {persona:14s} unit {unit}: {row['status']:8s} {row['steps']:4d} steps "
                          f"verified {row['verified_margin_db']:+.2f} dB, true {row['true_margin_db']:+.2f} dB, "
                          f"dropped {row['dropped_steps']}, {row['seconds']:.1f} s", flush=True)
    summary = {}
    print(f"\n{'preset':12s} {'screws':>6s} {'units':>5s} {'tuned':>5s} {'steps':>6s} {'dropped/1000':>12s} "
          f"{'false tuned':>11s} {'margin min/med/max dB':>22s}")
    for preset in args.presets.split(","):
        mine = [r for r in rows if r["preset"] == preset]
        steps = sum(r["steps"] for r in mine)
        tuned = [r for r in mine if r["status"] in ("tuned", "marginal")]
        margins = sorted(r["verified_margin_db"] for r in tuned)
        screws = CouplingMatrixFilter(preset=preset, **PRESETS.get(preset, {})).num_screws
        summary[preset] = {"screws": screws, "units": len(mine), "tuned": len(tuned), "steps": steps,
                           "dropped_per_1000": 1000 * sum(r["dropped_steps"] for r in mine) / max(steps, 1),
                           "false_tuned": sum(r["false_tuned"] for r in mine),
                           "margin_db": margins and [margins[0], statistics.median(margins), margins[-1]]}
        s = summary[preset]
        margin = "-" if not margins else f"{margins[0]:.2f} / {statistics.median(margins):.2f} / {margins[-1]:.2f}"
        print(f"{preset:12s} {screws:6d} {s['units']:5d} {s['tuned']:5d} {steps:6d} {s['dropped_per_1000']:12.2f} "
              f"{s['false_tuned']:11d} {margin:>22s}")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "summary": summary, "args": vars(args)}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
