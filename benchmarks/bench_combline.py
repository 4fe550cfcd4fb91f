"""The combline physics' figures (``docs/physics.md``, "Combline"): margins, z* spread, corners, starts, cost.

    python benchmarks/bench_combline.py --json benchmarks/results/combline.json

Per design (``ComblineFilter(preset=...)``, float64, one torch thread):

  design margin      the nominal unit's spec margin at mid travel as synthesised, before ``_polish``
                     builds its tuned state into the design
  nominal margin     the nominal unit's margin at mid travel (``nominal_margin_db``)
  margin at z*       min / max over ``--units`` seeded units (seeds 0, 1, ...) of ``tuned_margin_db``
                     (``solve_tuned``), and how many units met the spec (``tuned_found``)
  z* std / max       standard deviation over every unit's every screw of z*, and the largest |z*|
  corners            worst in-band return loss with every screw at its low limit, and at its high
                     limit: the worst (highest) over ``--corner-units`` seeded units
  random starts      median worst in-band return loss at ``--starts`` starts uniform over each
                     screw's travel (start k on corner unit k mod ``--corner-units``)
  basin              share of ``--units`` units x ``--draws`` draws passing at z* + h x uniform(-1, 1)
                     per screw, for each h of ``--basin``, against the coupling-matrix preset of the
                     same name and screws (its own units of the same seeds, its z*)
  units(8) s         wall time of ``units`` on 8 fresh seeds (1000-1007)

Also the coupling-matrix preset's margin at z* over the same seeds. ``--json`` writes the rows with
the command, the load average and the wall time (``benchmarks/doc_tables.py``, renderer ``combline``).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import torch

LOADS: list[float] = []


def design_margin(preset: str) -> float:
    """The nominal unit's margin at mid travel straight from the synthesis (before ``_polish``)."""
    from tunekit.filters.combline import ComblineFilter

    seen: list[float] = []

    class Unpolished(ComblineFilter):
        def _polish(self, rounds: int = 2) -> None:
            zeros = torch.zeros(1, self.num_screws, dtype=torch.float64, device=self.device)
            seen.append(float(self.spec.margin_db(self._sweep(zeros, self._nominal_unit()))[0]))
            super()._polish(rounds)

    Unpolished(preset=preset, dtype="float64")
    return seen[0]


def basin(model, units, tuned: torch.Tensor, widths: list[float], draws: int, seed: int) -> dict[str, float]:
    """Share of (unit, draw) passing at z* + h x uniform(-1, 1) per screw, per h."""
    n, m = tuned.shape
    g = torch.Generator().manual_seed(seed)
    shares = {}
    for h in widths:
        offsets = h * (2 * torch.rand(draws, n, m, generator=g, dtype=torch.float64) - 1)
        points = (tuned.double()[None] + offsets).clamp(min=model.screw_low.double(), max=model.screw_high.double())
        passed = [model.spec.margin_db(model.measure(points[d], units)) >= 0 for d in range(draws)]
        shares[f"{h:g}"] = float(torch.stack(passed).double().mean())
    return shares


def measure(preset: str, args) -> dict:
    from tunekit.filters.combline import ComblineFilter
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    started = time.perf_counter()
    model = ComblineFilter(preset=preset, dtype="float64")
    construct_s = time.perf_counter() - started
    LOADS.append(os.getloadavg()[0])
    row: dict = {"design": preset, "screws": model.num_screws, "coupling_screws": model.num_coupling_screws,
                 "construct_s": round(construct_s, 2), "nominal_margin_db": model.nominal_margin_db,
                 "design_margin_db": design_margin(preset)}

    units = model.units(torch.arange(args.units))
    tuned = model.tuned_screws(units)
    margins = units["tuned_margin_db"].double()
    row.update(units=args.units, tuned_found=int(units["tuned_found"].sum()),
               margin_min_db=float(margins.min()), margin_max_db=float(margins.max()),
               zstar_std=float(tuned.std()), zstar_max=float(tuned.abs().max()))
    LOADS.append(os.getloadavg()[0])

    corner_units = model.units(torch.arange(args.corner_units))
    corners = {}
    for label, corner in (("low", model.screw_low), ("high", model.screw_high)):
        rl = model.spec.worst_return_loss_db(model.measure(corner.expand(args.corner_units, -1), corner_units))
        corners[label] = {"max": float(rl.max()), "median": float(rl.median())}
    row.update(corner_units=args.corner_units, corners=corners)

    g = torch.Generator().manual_seed(args.seed)
    low, high = model.screw_low.double(), model.screw_high.double()
    starts = low + (high - low) * torch.rand(args.starts, model.num_screws, generator=g, dtype=torch.float64)
    on = torch.arange(args.starts) % args.corner_units
    sweep = model.measure(starts, corner_units[on])
    row.update(starts=args.starts, random_start_rl_median_db=float(model.spec.worst_return_loss_db(sweep).median()),
               random_start_passes=float(model.spec.passes(sweep).double().mean()))
    LOADS.append(os.getloadavg()[0])

    row["basin"] = basin(model, units, tuned, args.basin, args.draws, args.seed)
    matrix = CouplingMatrixFilter(preset=preset, coupling_screws=model.num_coupling_screws > 0, dtype="float64")
    assert matrix.num_screws == model.num_screws, (preset, matrix.num_screws, model.num_screws)
    matrix_units = matrix.units(torch.arange(args.units))
    matrix_tuned = matrix.tuned_screws(matrix_units)
    matrix_margin = matrix.spec.margin_db(matrix.measure(matrix_tuned, matrix_units))
    row["coupling_matrix"] = {"margin_min_db": float(matrix_margin.min()), "margin_max_db": float(matrix_margin.max()),
                              "basin": basin(matrix, matrix_units, matrix_tuned, args.basin, args.draws, args.seed)}
    LOADS.append(os.getloadavg()[0])

    fresh = torch.arange(1000, 1008)
    started = time.perf_counter()
    model.units(fresh)
    row["units8_s"] = time.perf_counter() - started
    LOADS.append(os.getloadavg()[0])
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", nargs="+", default=["paper-4", "chebyshev-6", "cavity-12"])
    parser.add_argument("--units", type=int, default=20, help="seeded units for the margins, z* and the basin")
    parser.add_argument("--corner-units", type=int, default=30, help="seeded units for the corners and starts")
    parser.add_argument("--starts", type=int, default=300, help="random starts, uniform over the travel")
    parser.add_argument("--basin", type=lambda s: [float(h) for h in s.split(",")], default=[0.2, 0.3, 0.5],
                        help="comma-separated half-widths h of the basin check")
    parser.add_argument("--draws", type=int, default=10, help="basin draws per unit and h")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    LOADS.append(os.getloadavg()[0])
    rows = []
    for preset in args.presets:
        row = measure(preset, args)
        rows.append(row)
        print(f"{preset:12s} screws {row['screws']:2d}  design {row['design_margin_db']:+.1f} dB  nominal "
              f"{row['nominal_margin_db']:+.1f} dB  z* {row['margin_min_db']:+.1f} to {row['margin_max_db']:+.1f} dB "
              f"({row['tuned_found']}/{row['units']})  z* std {row['zstar_std']:.2f} max {row['zstar_max']:.1f}  "
              f"corners {row['corners']['low']['max']:.1f} / {row['corners']['high']['max']:.1f} dB  starts "
              f"{row['random_start_rl_median_db']:.1f} dB  basin {row['basin']} (coupling-matrix "
              f"{row['coupling_matrix']['basin']}, margin {row['coupling_matrix']['margin_min_db']:+.1f} dB)  "
              f"units(8) {row['units8_s']:.1f} s", flush=True)
    if args.json:
        data = {"command": shlex.join(["python", "benchmarks/bench_combline.py", *sys.argv[1:]]),
                "threads": args.threads, "cpus": os.cpu_count(), "seed": args.seed, "draws": args.draws,
                "load_average": {"min": min(LOADS), "max": max(LOADS)},
                "wall_s": round(time.perf_counter() - started, 1), "rows": rows}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(data, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
