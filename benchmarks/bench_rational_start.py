"""The rational start against the design start on the 200 CST sweeps of ``../shared/data/filter12-cst/``.

    python benchmarks/bench_rational_start.py              # the first 20 files
    python benchmarks/bench_rational_start.py --files 0    # all 200
    python benchmarks/bench_rational_start.py --files 0 --json benchmarks/results/rational-start.json   # docs/diagnosis.md

Each file is fitted by ``extract`` twice, on the same points (every fifth of the 1001: 201), with the
recipe's topology (``recipes/diagnosis/filter12-cst.toml``: the order-12 chain plus the folded cross
couplings 2-11, 3-10, 4-9, 5-8, one Qu, port phase loading free), the recipe's Qu as the starting Qu
and ``extract``'s defaults otherwise (12 restarts for a fit above 3 x noise):

- **design**: from the recipe's design matrix, as ``tunekit diagnose`` does;
- **rational**: from ``tunekit.filters.rational.rational_start`` (matrix, loss and phase loading found
  from the sweep alone), its own figures printed too (``rational start``: the start on the topology
  before ``extract``; ``rational fit``: the N-resonator fit it was folded from, every folded entry kept).

Errors are on all 1001 points over 12690-12770 MHz: rms of the dB difference of |S11| and of |S21|,
model against file. Qu is the mean over the resonators; the frequency offset is
``-mean(M_kk - M_kk,design) BW / 2``. Times are wall-clock seconds per file, one torch thread, batches
of 10 files.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from tunekit.filters.diagnose import read_touchstone
from tunekit.filters.extraction import Topology, extract, measured_response
from tunekit.filters.rational import rational_start
from tunekit.recipe import load_recipe

ROOT = Path(__file__).resolve().parents[1]
EM_FOLDER = ROOT.parent / "shared" / "data" / "filter12-cst"
RECIPE = ROOT / "recipes" / "diagnosis" / "filter12-cst.toml"
CROSS = [(2, 11), (3, 10), (4, 9), (5, 8)]
JUDGED_MHZ = (12690.0, 12770.0)
BATCH = 10


def db(s: torch.Tensor) -> torch.Tensor:
    return 20.0 * torch.log10(s.abs().clamp_min(1e-12))


def figures(fit, f, s11, s21, design, passband, bandwidth, fbw):
    """Per file: S11 and S21 rms dB over ``JUDGED_MHZ``, mean Qu, frequency offset MHz."""
    m11, m21, _ = measured_response(fit, f, passband)
    judged = (f >= JUDGED_MHZ[0]) & (f <= JUDGED_MHZ[1])
    rms = lambda a, b: (db(a) - db(b))[:, judged].pow(2).mean(dim=1).sqrt()  # noqa: E731
    q = (1.0 / (fbw * fit.loss.clamp_min(1e-12))).mean(dim=1)
    offset = -(torch.diagonal(fit.matrix, dim1=1, dim2=2)[:, 1:-1] - torch.diagonal(design)[1:-1]).mean(dim=1) * bandwidth / 2
    return rms(m11, s11), rms(m21, s21), q, offset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=20, help="the first this many files (0: all)")
    parser.add_argument("--json", type=Path, default=None, help="also write the table's rows here (benchmarks/doc_tables.py)")
    args = parser.parse_args()
    import json
    import os
    import shlex

    loads = [os.getloadavg()[0]]
    started_all = time.perf_counter()
    torch.set_num_threads(1)
    files = sorted(EM_FOLDER.glob("*_Sprms.s2p"))[: args.files or None]
    model = load_recipe(str(RECIPE)).component("filter").build()
    design = torch.as_tensor(np.asarray(model.design), dtype=torch.float64)
    topology = Topology.of_design(model.design, CROSS)
    passband = (model.plan.f1_mhz, model.plan.f2_mhz)
    bandwidth, fbw = model.plan.bandwidth_mhz, model.plan.fractional_bandwidth
    q0 = float(model.values["q_unloaded"])
    sweeps = [read_touchstone(p) for p in files]
    f = sweeps[0].frequencies_mhz
    s11, s21, s22 = (torch.cat([getattr(s, k) for s in sweeps]) for k in ("s11", "s21", "s22"))
    every = slice(None, None, 5)
    kw = dict(passband_mhz=passband, design=model.design, q_unloaded=q0, topology=topology)
    print(f"{len(files)} files of {EM_FOLDER}, recipe {RECIPE.relative_to(ROOT)}: order {topology.order}, "
          f"{len(topology.entries)} entries, passband {passband[0]:g}-{passband[1]:g} MHz; fit on {len(f[every])} "
          f"points, judged on {int(((f >= JUDGED_MHZ[0]) & (f <= JUDGED_MHZ[1])).sum())} over "
          f"{JUDGED_MHZ[0]:g}-{JUDGED_MHZ[1]:g} MHz")

    rows = {}
    parts = {"design": [], "rational start": [], "rational fit": [], "rational": []}
    seconds = {"design": 0.0, "rational start": 0.0, "rational": 0.0}
    dropped, residual = [], {"design": [], "rational": []}
    for i in range(0, len(files), BATCH):
        b = slice(i, i + BATCH)
        data = (f[every], s11[b, every], s21[b, every], s22[b, every])
        start = time.perf_counter()
        fit = extract(*data, **kw)
        seconds["design"] += time.perf_counter() - start
        parts["design"].append(fit)
        residual["design"].append(fit.residual)
        start = time.perf_counter()
        rs = rational_start(*data, passband_mhz=passband, topology=topology)
        seconds["rational start"] += time.perf_counter() - start
        parts["rational start"].append(SimpleNamespace(matrix=rs.matrix, loss=rs.loss, phase=rs.phase, dispersion=None))
        parts["rational fit"].append(SimpleNamespace(matrix=rs.folded, loss=rs.loss, phase=rs.phase, dispersion=None))
        dropped.append(rs.dropped)
        start = time.perf_counter()
        fit = extract(*data, **kw, start=rs.matrix, start_phase=rs.phase, start_loss=rs.loss)
        seconds["rational"] += time.perf_counter() - start  # the start's time is added below
        parts["rational"].append(fit)
        residual["rational"].append(fit.residual)
        print(f"  files {i}-{min(i + BATCH, len(files)) - 1} done", flush=True)
        loads.append(os.getloadavg()[0])
    seconds["rational"] += seconds["rational start"]
    for name, fits in parts.items():
        # what measured_response reads (no dispersion, the lumped frequency mapping)
        merged = SimpleNamespace(**{k: torch.cat([getattr(p, k) for p in fits]) for k in ("matrix", "loss", "phase")},
                                 dispersion=None, cutoff_mhz=None)
        rows[name] = figures(merged, f, s11, s21, design, passband, bandwidth, fbw)
    dropped = torch.cat(dropped)
    residual = {k: torch.cat(v) for k, v in residual.items()}

    n = len(files)
    med = lambda t: float(t.median())  # noqa: E731
    p90 = lambda t: float(torch.quantile(t, 0.9))  # noqa: E731
    print(f"\n| start | S11 rms dB (median / p90) | S21 rms dB (median / p90) | Qu (median) | offset MHz (median) "
          f"| within 3 x noise | residual (median) | s per file |")
    print("|---|---|---|---|---|---|---|---|")
    table = []
    for name in ("design", "rational start", "rational fit", "rational"):
        a, b, q, off = rows[name]
        label = {"design": "design -> extract", "rational": "rational -> extract"}.get(name, name)
        within = f"{int((residual[name] <= 3.0).sum())} of {n}" if name in residual else "-"
        res = f"{med(residual[name]):.1f}" if name in residual else "-"
        sec = f"{seconds[name] / n:.1f}" if name in seconds else "-"
        line = (f"| {label} | {med(a):.2f} / {p90(a):.2f} | {med(b):.2f} / {p90(b):.2f} | {med(q):.0f} | {med(off):+.3f} "
                f"| {within} | {res} | {sec} |")
        table.append(line)
        print(line)
    note = (f"rational start: dropped folded entries rms median {med(dropped):.3f} (p90 {p90(dropped):.3f}); "
            f"rational -> extract better than design -> extract in S11 rms on "
            f"{int((rows['rational'][0] < rows['design'][0]).sum())} and in S21 rms on "
            f"{int((rows['rational'][1] < rows['design'][1]).sum())} of {n} files")
    print("\n" + note)
    if args.json:
        command = ["python", "benchmarks/bench_rational_start.py", "--files", str(args.files), "--json", str(args.json)]
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "command": shlex.join(command), "files": n, "lines": table, "note": note,
            "load_average": {"min": min(loads), "max": max(loads)}, "wall_s": round(time.perf_counter() - started_all, 1),
        }, indent=1) + "\n", encoding="utf-8")
    print("\nper file: S11 / S21 rms dB, Qu, offset MHz (design -> extract | rational -> extract)")
    for k, path in enumerate(files):
        d, r = (tuple(float(t[k]) for t in rows[name]) for name in ("design", "rational"))
        print(f"  {path.name}: {d[0]:5.2f} / {d[1]:5.2f}, {d[2]:5.0f}, {d[3]:+.3f} | {r[0]:5.2f} / {r[1]:5.2f}, "
              f"{r[2]:5.0f}, {r[3]:+.3f}")
    if not math.isfinite(med(rows["rational"][0])):
        raise SystemExit("non-finite figures")


if __name__ == "__main__":
    main()
