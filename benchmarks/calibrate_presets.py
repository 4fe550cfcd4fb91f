"""Calibration numbers of the coupling-matrix presets (quoted in ``tunekit/filters/presets.py``).

    python benchmarks/calibrate_presets.py [--presets paper-4 easy-2] [--starts 1000] [--units 200]
        [--coupling-screws] [--set sensitivity=0.3 offset_spread=0.6] [--json FILE.json]

``--presets`` may be given more than once: ``--set`` and ``--coupling-screws`` after a ``--presets``
apply to that group only (given before the first one, to every group), and each group starts from
the same random state, so one command with two groups measures what two commands would, e.g.

    python benchmarks/calibrate_presets.py --threads 1 --presets paper-4 folded-4-2 --set port_coupling_screws=True \
        --presets chebyshev-8 folded-6-2 --coupling-screws --json benchmarks/results/calibration.json

For each preset, in float64:
  units pass at z*   share of seeded units whose tuned positions meet the spec, and the worst margin
  corners            worst in-band return loss with every screw at its low limit, and at its high
                     limit: the nominal unit, and median / max over the seeded units (and the unit
                     2 standard deviations of the spread out that the constructor checks)
  random starts      median worst in-band return loss at the random starts
  basin              half-width h of the cube z* +- h where 95 % of sampled points pass (nominal unit)
  axis basin         smallest over screws of how far one screw alone may move and still pass
  start passes       share of random starts (uniform in the limits) that already pass
  steps to z*        ceil(max_k |z_k - z*_k| / 0.25) from random starts: p10 / median / p90 / max
  oracle steps       moves of a tuner walking straight to z* (<= 0.25 per screw) until the spec
                     first holds (it stops inside the basin): p10 / median / p90 / max
  greedy             a coordinate tuner that sees only S11: success within 200 moves, median moves
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import shlex
import sys
import time
from pathlib import Path

import torch

from tunekit.filters import CouplingMatrixFilter
from tunekit.filters.presets import PRESETS

STEP = 0.25


def passes(model, screws, units):
    return model.spec.passes(model.measure(screws, units))


def cube_basin(model, units, tuned, samples=2000, share=0.95, generator=None):
    """Largest h (bisection) such that ``share`` of points in z* +- h pass (nominal unit)."""
    lo, hi = 0.0, 3.0
    noise = torch.rand(samples, model.num_screws, generator=generator, dtype=torch.float64) * 2 - 1
    for _ in range(20):
        h = 0.5 * (lo + hi)
        ok = passes(model, tuned + h * noise, units).double().mean().item()
        lo, hi = (h, hi) if ok >= share else (lo, h)
    return lo


def axis_basin(model, units, tuned):
    deltas = torch.linspace(0, 3, 601, dtype=torch.float64)
    worst = math.inf
    for k in range(model.num_screws):
        for sign in (1.0, -1.0):
            z = tuned.repeat(len(deltas), 1)
            z[:, k] += sign * deltas
            ok = passes(model, z, units)
            first_fail = (~ok).nonzero()
            reach = deltas[first_fail[0, 0] - 1].item() if len(first_fail) else 3.0
            worst = min(worst, reach)
    return worst


def distance(model, sweep):
    """The paper's delta: root sum of squares of S11 above the spec line over the passband."""
    inband = model.spec.passband_mask(sweep.frequencies_mhz)
    excess = (sweep.s11_db()[:, inband] + model.spec.return_loss_db).clamp_min(0)
    return excess.pow(2).sum(dim=1).sqrt()


def greedy(model, start, units, max_moves=200):
    """Coordinate search on the S11 distance; each accepted move is one move of one screw."""
    n, m = start.shape
    z = start.clone()
    step = torch.full((n,), STEP, dtype=z.dtype)
    moves = torch.zeros(n, dtype=torch.int64)
    done = passes(model, z, units)
    eye = torch.eye(m, dtype=z.dtype)
    directions = torch.cat((eye, -eye))  # (2m, m)
    repeat_units = units[torch.arange(n).repeat_interleave(2 * m)]
    current = distance(model, model.measure(z, units))
    for _ in range(max_moves * 2):
        if bool(done.all()):
            break
        candidates = z[:, None, :] + step[:, None, None] * directions[None]
        candidates = torch.maximum(torch.minimum(candidates, model.screw_high), model.screw_low)
        d = distance(model, model.measure(candidates.reshape(-1, m), repeat_units)).reshape(n, 2 * m)
        best, which = d.min(dim=1)
        better = (best < current - 1e-9) & ~done & (moves < max_moves)
        z = torch.where(better[:, None], candidates[torch.arange(n), which], z)
        current = torch.where(better, best, current)
        moves += better.long()
        step = torch.where(~better & ~done, (step / 2).clamp_min(STEP / 16), step)
        done = done | passes(model, z, units)
    return done, moves


class _Group(argparse.Action):
    """``--presets``: start a new group of presets; the options that follow it are its own."""

    def __call__(self, parser, namespace, values, option_string=None):
        groups = getattr(namespace, "groups", None) or []
        groups.append({"presets": list(values), "set": [], "coupling_screws": False})
        namespace.groups = groups


class _GroupOption(argparse.Action):
    """``--set`` / ``--coupling-screws``: to the latest ``--presets`` group, or to every group before the first."""

    def __call__(self, parser, namespace, values, option_string=None):
        groups = getattr(namespace, "groups", None)
        target = groups[-1] if groups else namespace.common
        if option_string == "--coupling-screws":
            target["coupling_screws"] = True
        else:
            target["set"].extend(values)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="*", action=_Group, metavar="PRESET",
                        help="a group of presets (default: all); repeatable, each with its own --set / --coupling-screws")
    parser.add_argument("--starts", type=int, default=1000)
    parser.add_argument("--units", type=int, default=200)
    parser.add_argument("--greedy-starts", type=int, default=100)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--coupling-screws", nargs=0, action=_GroupOption, help="put a screw on every inner coupling too")
    parser.add_argument("--set", nargs="*", action=_GroupOption, metavar="KEY=VALUE",
                        help="override filter parameters (a Python literal each), e.g. sensitivity=0.3")
    parser.add_argument("--json", type=Path, help="also write every preset's figures and this command to this file")
    parser.set_defaults(groups=None, common={"set": [], "coupling_screws": False})
    args = parser.parse_args()
    groups = args.groups or [{"presets": list(PRESETS), "set": [], "coupling_screws": False}]
    torch.set_num_threads(args.threads)
    rows, loads, t_start = [], [os.getloadavg()[0]], time.perf_counter()
    for group in groups:
        items = args.common["set"] + group["set"]
        overrides = {key: ast.literal_eval(value) for key, value in (item.split("=", 1) for item in items)}
        if args.common["coupling_screws"] or group["coupling_screws"]:
            overrides["coupling_screws"] = True
        rows += calibrate(group["presets"] or list(PRESETS), overrides, args, loads)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        data = {"command": shlex.join(["python", "benchmarks/calibrate_presets.py", *sys.argv[1:]]),
                "threads": args.threads, "cpus": os.cpu_count(),
                "load_average": {"min": min(loads), "max": max(loads)}, "wall_s": time.perf_counter() - t_start,
                "units": args.units, "starts": args.starts, "greedy_starts": args.greedy_starts, "rows": rows}
        args.json.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")


def calibrate(presets, overrides, args, loads):
    """Print every preset's figures with ``overrides``; return them, one dict per preset."""
    rows = []
    g = torch.Generator().manual_seed(0)
    for name in presets:
        t0 = time.perf_counter()
        model = CouplingMatrixFilter(preset=name, dtype="float64", **overrides)
        units = model.units(torch.arange(args.units))
        tuned = model.tuned_screws(units)
        ok = model.spec.margin_db(model.measure(tuned, units))
        nominal_values = {**overrides, "offset_spread": 0, "sensitivity_spread": 0, "coupling_error": 0}
        nominal = CouplingMatrixFilter(preset=name, dtype="float64", **nominal_values)
        nominal_unit = nominal.units([0])
        nominal_tuned = nominal.tuned_screws(nominal_unit)
        basin = cube_basin(nominal, nominal_unit, nominal_tuned, generator=g)
        axis = axis_basin(nominal, nominal_unit, nominal_tuned)

        pick = torch.randint(0, args.units, (args.starts,), generator=g)
        start_units = units[pick]
        start = model.sample_screws(args.starts, generator=g)
        target = tuned[pick]
        start_sweep = model.measure(start, start_units)
        start_pass = model.spec.passes(start_sweep).double().mean().item()
        start_rl = model.spec.worst_return_loss_db(start_sweep).median().item()
        corner_text, corner_rl, corner_values = [], [], []
        corners = zip(("low", "high"), (model.screw_low, model.screw_high), model.corner_return_loss_db(),
                      model.corner_spread_return_loss_db())
        for label, corner, nominal_rl, spread_rl in corners:
            rl = model.spec.worst_return_loss_db(model.measure(corner.expand(args.units, -1), units))
            corner_rl.append(rl)
            corner_values.append((label, nominal_rl, spread_rl))
            corner_text.append(f"{label} {nominal_rl:.2f} / {rl.median().item():.2f} / {rl.max().item():.2f} "
                               f"(2-sigma unit {spread_rl:.2f})")
        oracle = torch.ceil((start - target).abs().max(dim=1).values / STEP)
        z, to_spec = start.clone(), torch.zeros(args.starts)
        done = passes(model, z, start_units)
        for _ in range(100):
            z = z + (target - z).clamp(-STEP, STEP)
            to_spec += (~done).float()
            done = done | passes(model, z, start_units)
        q = lambda t: [int(t.quantile(p).item()) for p in (0.1, 0.5, 0.9)] + [int(t.max().item())]
        gs = args.greedy_starts
        success, moves = greedy(model, start[:gs], start_units[:gs])
        print(f"== {name}: {model.num_screws} screws ({', '.join(model.screw_names)}), "
              f"{model.plan.f1_mhz:g}-{model.plan.f2_mhz:g} MHz, spec RL {model.spec.return_loss_db:g} dB")
        print(f"  units pass at z*   {ok.ge(0).double().mean().item():.3f} (worst margin {ok.min().item():+.2f} dB, "
              f"nominal {float(nominal.spec.margin_db(nominal.measure(nominal_tuned, nominal_unit))[0]):+.2f} dB)")
        print(f"  basin (cube, 95%)  +-{basin:.3f} screw units; axis basin +-{axis:.3f}")
        print(f"  corners (dB)       nominal / median / max over units: {'; '.join(corner_text)}")
        print(f"  random starts      median worst in-band RL {start_rl:.2f} dB, already passing {start_pass:.4f}")
        print(f"  steps to z*        p10/median/p90/max {q(oracle)}  (mean {oracle.mean().item():.1f})")
        print(f"  oracle steps       p10/median/p90/max {q(to_spec)}  never {int((~done).sum())}")
        print(f"  greedy (S11 only)  success {success.double().mean().item():.3f} within 200 moves, "
              f"median moves {int(moves[success].median().item()) if success.any() else -1}")
        seconds = time.perf_counter() - t0
        print(f"  ({seconds:.1f} s)", flush=True)
        loads.append(os.getloadavg()[0])
        corners = [(c.median().item(), c.max().item()) for c in corner_rl]
        rows.append({
            "preset": name, "options": overrides, "screws": model.num_screws, "screw_names": list(model.screw_names),
            "sensitivity": float(model.values["sensitivity"]),
            "pass_at_zstar": ok.ge(0).double().mean().item(), "worst_margin_db": ok.min().item(),
            "basin": basin, "axis_basin": axis,
            "corners_db": {label: {"nominal": float(nominal_rl), "median": median, "max": worst, "two_sigma": float(spread_rl)}
                           for (label, nominal_rl, spread_rl), (median, worst) in zip(corner_values, corners)},
            "random_start_rl_median_db": start_rl, "random_start_pass": start_pass,
            "steps_to_zstar": q(oracle), "oracle_steps": q(to_spec), "oracle_never": int((~done).sum()),
            "greedy_success": success.double().mean().item(),
            "greedy_median_moves": int(moves[success].median().item()) if success.any() else None,
            "seconds": seconds})
    return rows


if __name__ == "__main__":
    main()
