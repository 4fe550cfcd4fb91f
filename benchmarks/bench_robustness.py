"""Robustness sweep: each tuner as ONE physics mismatch at a time grows (issue 22, "Robustness sweep").

    python benchmarks/bench_robustness.py                                   # every mismatch, 10 units, the 2 classical tuners
    python benchmarks/bench_robustness.py --run /tmp/qs-seed1               # + a trained quick-start TD3 run
    python benchmarks/bench_robustness.py --quick                           # levels 0 and the largest only
    python benchmarks/bench_robustness.py --mismatches leakage noise --units 20
    python benchmarks/bench_robustness.py --mismatches delay --agents --run A --run B --json out.json

What every agent assumed is the coupling-matrix preset ``paper-4`` as it ships: the model tuner's model
is that preset unmodified, the quick-start TD3 was trained on it, coordinate search assumes nothing. The
units it tunes are ``coupling-matrix`` paper-4 units with ONE option changed from the preset
(``tunekit/filters/coupling_matrix.py``; level 0 is the preset itself):

- ``screw-law``: ``nonlinearity`` (preset 0.05; the screws bite (1 + nl z) times as hard at depth z);
- ``cross-talk``: ``leakage`` (preset 0.02; a resonator screw's pull on its adjacent couplings);
- ``dispersion``: ``dispersion_slope`` (couplings scale as 1 + slope (f - f0) / BW across the sweep);
- ``qu-spread``: ``q_spread`` (log-normal spread of each resonator's Qu around the preset's 3000);
- ``parasitics``: ``parasitic_coupling`` (std of the couplings between resonators the design leaves uncoupled);
- ``delay``: ``delay_spread_ns`` (std of each unit's residual one-way port delay after calibration, per port);
- ``noise``: ``bench.noise_db`` / ``bench.noise_deg`` (trace noise, the phase std 10 deg per dB).

Coupling-screw ``loading`` is not swept: paper-4 has no coupling screws, so it changes nothing.

Held-out units (seeds ``UNIT_SEED0`` + k, never drawn in training), each started at its own z* plus
``--start-sigma`` x N(0, 1) screw units (clipped to the travel, ``numpy`` seed 7): the same starts for every
agent and, since no swept option moves z*, for every level. The oracle walks every screw straight to
the served unit's z* by at most one step and stops at the first passing state (``TuningEnv.oracle_steps``;
a unit that fails at its own z* counts the steps to z*). Per row and agent: units tuned / units and the
mean over the tuned units of moves / oracle moves.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foreign_physics import AGENTS, UNIT_SEED0, run_episodes  # noqa: E402

from tunekit.filters.coupling_matrix import CouplingMatrixFilter  # noqa: E402
from tunekit.plugins import registry  # noqa: E402

PRESET = "paper-4"
# mismatch -> (levels, the filter options of one level); the first level is the preset's own physics
MISMATCHES = {
    "screw-law": ([0.05, 0.15, 0.25, 0.32], lambda v: {"nonlinearity": v}),
    "cross-talk": ([0.02, 0.1, 0.2, 0.4], lambda v: {"leakage": v}),
    "dispersion": ([0.0, 0.1, 0.2, 0.4], lambda v: {"dispersion_slope": v} if v else {}),
    "qu-spread": ([0.0, 0.3, 0.6, 1.0], lambda v: {"q_spread": v}),
    "parasitics": ([0.0, 0.005, 0.01, 0.02], lambda v: {"parasitic_coupling": v}),
    "delay": ([0.0, 0.01, 0.03, 0.1], lambda v: {"delay_spread_ns": v}),
    "noise": ([0.0, 0.05, 0.1, 0.2], lambda v: {"bench": {"noise_db": v, "noise_deg": 10 * v}} if v else {}),
}
OPTION_NAME = {"screw-law": "nonlinearity", "cross-talk": "leakage", "dispersion": "dispersion_slope",
               "qu-spread": "q_spread", "parasitics": "parasitic_coupling", "delay": "delay_spread_ns",
               "noise": "noise_db"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mismatches", nargs="+", default=list(MISMATCHES), choices=list(MISMATCHES))
    parser.add_argument("--units", type=int, default=10)
    parser.add_argument("--agents", nargs="*", default=list(AGENTS), choices=list(AGENTS))
    parser.add_argument("--run", action="append", default=[], help="a trained paper-4 run folder (e.g. /tmp/qs-seed1)")
    parser.add_argument("--start-sigma", type=float, default=0.6)
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--quick", action="store_true", help="only level 0 (once) and each mismatch's largest level")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--restarts", type=int, default=AGENTS["model-tuner"]["restarts"],
                        help="the model tuner's random restarts of a lost fit (bench_foreign_physics.AGENTS: 0; "
                             "the agent's default: 12)")
    parser.add_argument("--json", help="also write the table's rows here (benchmarks/doc_tables.py renders them)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    started = time.time()

    trained = [load_run(path) for path in args.run]
    columns = [*args.agents, *(label for label, _, _ in trained)]
    print(f"paper-4 units {UNIT_SEED0}..{UNIT_SEED0 + args.units - 1}, starts z* + N(0, {args.start_sigma:g}), "
          f"max {args.max_steps} steps; cells: tuned/{args.units}, mean moves / oracle over the tuned units\n", flush=True)
    header = "| mismatch | level | pass at z* | oracle moves | " + " | ".join(columns) + " |"
    print(header)
    print("|" + "---|" * (4 + len(columns)), flush=True)
    baseline_done = False
    rows = []
    for name in args.mismatches:
        levels, options_of = MISMATCHES[name]
        for i, level in enumerate(levels):
            if i == 0 and baseline_done:
                continue  # level 0 of every mismatch is the preset itself: one row
            if args.quick and 0 < i < len(levels) - 1:
                continue
            cells, extra = evaluate(args, options_of(level), trained)
            label = ("none (preset)", "0") if i == 0 else (name, f"{OPTION_NAME[name]}={level:g}")
            baseline_done = baseline_done or i == 0
            print(f"| {label[0]} | {label[1]} | {extra} | " + " | ".join(cells) + " |", flush=True)
            passing, oracle = extra.split(" | ")
            rows.append({"mismatch": label[0], "level": label[1], "pass_at_zstar": passing, "oracle_moves": oracle,
                         "cells": dict(zip(columns, cells))})
    print(f"\n{time.time() - started:.0f} s wall")
    if args.json:
        import json

        Path(args.json).write_text(json.dumps({
            # run folders as RUN_1, RUN_2, ...: a path of this machine says nothing to a reader
            "command": "python benchmarks/bench_robustness.py " + " ".join(
                {path: f"RUN_{k + 1}" for k, path in enumerate(args.run)}.get(word, word) for word in sys.argv[1:]),
            "units": args.units, "columns": columns, "rows": rows}, indent=1) + "\n")


def load_run(path: str):
    from tunekit.runs import load_trained

    built = load_trained(path).built
    return f"TD3 {path.rstrip('/').split('/')[-1]}", built.agent, built.env.observation


def evaluate(args, options: dict, trained) -> tuple[list[str], str]:
    """``(one cell per agent, "pass at z* | oracle moves")`` on the units with ``options``."""
    # the corner check guards a training task against near-tuned traps at the ends of travel; it refuses the
    # preset's sensitivity already at nonlinearity 0.1 or leakage 0.05, and these starts never visit the corners
    model = CouplingMatrixFilter(preset=PRESET, check_corners=False, **options)
    seeds = torch.arange(UNIT_SEED0, UNIT_SEED0 + args.units)
    units = model.units(seeds)
    tuned = units["tuned_screws"].double()
    low, high = model.screw_low.double(), model.screw_high.double()
    rng = np.random.default_rng(7)
    noise = torch.as_tensor(rng.standard_normal(tuple(tuned.shape)))
    starts = torch.minimum(torch.maximum(tuned + args.start_sigma * noise, low), high).to(model.dtype)
    at_zstar = model.spec.worst_return_loss_db(model.measure(units["tuned_screws"], units))
    passing = int((at_zstar >= model.spec.return_loss_db).sum()) if hasattr(model.spec, "return_loss_db") else -1
    observation = registry("observation").get("s11-db").build({})
    _, _, _, oracle = run_episodes(model, observation, None, starts, seeds, args.max_steps)
    oracle = oracle.double()
    cells = []
    for name in args.agents:
        settings = {**AGENTS[name], "restarts": args.restarts} if name == "model-tuner" else AGENTS[name]
        agent = registry("agent").get(name).build(settings)
        observation = registry("observation").get("s11-db").build({})
        setup_model = CouplingMatrixFilter(preset=PRESET) if name == "model-tuner" else None  # its model: the preset
        cells.append(cell(args, model, observation, agent, starts, seeds, oracle, setup_model, False))
    for _, agent, observation in trained:
        state = observation.state_dict() if hasattr(observation, "state_dict") else None
        restore = observation.setup
        if state is not None:  # keep the trained fit: the env's setup would refit it on these units
            observation.setup = lambda *a, **k: observation.load_state_dict(state)  # noqa: E731
        try:
            cells.append(cell(args, model, observation, agent, starts, seeds, oracle, None, True))
        finally:
            observation.setup = restore
    return cells, f"{passing}/{args.units} | {float(oracle.mean()):.1f}"


def cell(args, model, observation, agent, starts, seeds, oracle, setup_model, trained) -> str:
    try:
        success, steps, _, _ = run_episodes(model, observation, agent, starts, seeds, args.max_steps,
                                            setup_model, trained=trained)
    except Exception as exc:  # a tuner that cannot run on this physics is a cell, not a crash
        return f"failed: {type(exc).__name__}"
    ok = success.bool()
    ratio = float((steps[ok].double() / oracle[ok].clamp_min(1)).mean()) if ok.any() else math.nan
    return f"{int(ok.sum())}/{len(seeds)}, {ratio:.2f}x" if ok.any() else f"0/{len(seeds)}"


if __name__ == "__main__":
    main()
