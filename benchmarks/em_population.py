"""What the 200 CST fits say about the design: its twin (median matrix, spread) and geometry -> couplings.

    python benchmarks/bench_diagnosis.py --sections em --out benchmarks/out/diagnosis   # writes em.json
    python benchmarks/em_population.py benchmarks/out/diagnosis/em.json [--folds 5] [--twin twin.toml]
    python benchmarks/em_population.py benchmarks/out/diagnosis/em.json --json benchmarks/results/em-population.json

``--json PATH`` also writes the figures (per entry: median, spread, R^2, the parameters that move it
most; Qu per cavity) and the command (benchmarks/doc_tables.py renders docs/diagnosis.md's table from them).

Reads the ``tunekit diagnose --json`` rows of the CST files (only the reliable ones count) and the
geometry of each file (its ``! Parameters = {...}`` comment, 19 parameters that vary):

- **the twin**: the median extracted matrix over the units (the design as built), the spread of
  each entry (standard deviation over units), the median Qu per cavity, the dispersion slopes;
  ``--twin`` writes it as a ``coupling-matrix`` filter recipe (``matrix``, ``q_unloaded``);
- **geometry -> couplings**: a ridge regression of each matrix entry on the standardised geometry
  parameters, judged by K-fold cross-validation on held-out files (R^2 per entry), and for each
  entry the parameters that move it most (the screw model of this real design: cavity lengths move
  the self couplings, iris heights the couplings).

Seeded (the folds); numpy only.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

_PARAMETERS = re.compile(r"Parameters\s*=\s*\{([^}]*)\}")


def geometry(path: str | Path) -> dict[str, float]:
    """The ``! Parameters = {a=1; b=2}`` comment of a Touchstone file, as numbers."""
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line in handle:
            if not line.startswith("!"):
                break
            match = _PARAMETERS.search(line)
            if match:
                pairs = (item.split("=", 1) for item in match.group(1).split(";") if "=" in item)
                return {k.strip(): float(v) for k, v in pairs}
    return {}


def ridge_cv_r2(x: np.ndarray, y: np.ndarray, folds: int, alpha: float, seed: int = 0) -> np.ndarray:
    """``(E,)`` cross-validated R^2 of a ridge regression of each column of ``y`` on ``x`` (standardised)."""
    n = x.shape[0]
    order = np.random.default_rng(seed).permutation(n)
    predicted = np.zeros_like(y)
    for k in range(folds):
        test = order[k::folds]
        train = np.setdiff1d(order, test)
        mu, sd = x[train].mean(0), x[train].std(0) + 1e-12
        xt = (x[train] - mu) / sd
        ym = y[train].mean(0)
        coef = np.linalg.solve(xt.T @ xt + alpha * np.eye(x.shape[1]), xt.T @ (y[train] - ym))
        predicted[test] = ((x[test] - mu) / sd) @ coef + ym
    residual = ((y - predicted) ** 2).sum(0)
    total = ((y - y.mean(0)) ** 2).sum(0)
    return 1.0 - residual / np.maximum(total, 1e-300)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("fits", help="the JSON list of tunekit diagnose --json on the CST files")
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--alpha", type=float, default=1.0, help="ridge penalty on the standardised parameters")
    parser.add_argument("--twin", help="write the twin as a coupling-matrix filter recipe (TOML)")
    parser.add_argument("--json", default=None, help="also write the figures here (benchmarks/doc_tables.py renders them)")
    args = parser.parse_args(argv)
    started, load = time.perf_counter(), os.getloadavg()[0]
    fits = json.loads(Path(args.fits).read_text())

    rows = [r for r in fits if r["reliable"]]
    if len(rows) < 2 * args.folds:
        raise SystemExit(f"{args.fits}: {len(rows)} reliable fits; the population needs at least {2 * args.folds}")
    matrices = np.array([r["matrix"] for r in rows])  # (n, K, K)
    size = matrices.shape[1]
    # the sign of a row is free in a coupling matrix: take each unit's signs to agree with the median's
    reference = np.median(matrices, axis=0)
    for m in matrices:
        for k in range(1, size - 1):
            if np.sign(m[k, k - 1]) != np.sign(reference[k, k - 1]) and m[k, k - 1] != 0:
                m[k, :] *= -1
                m[:, k] *= -1
    design = np.median(matrices, axis=0)
    spread = matrices.std(axis=0)
    entries = [(i, j) for i in range(size) for j in range(i, size) if abs(design[i, j]) > 1e-6 or i == j and 0 < i < size - 1]
    label = lambda k: "S" if k == 0 else ("L" if k == size - 1 else str(k))  # noqa: E731
    names = [f"M{label(i)}-{label(j)}" for i, j in entries]
    values = np.array([[m[i, j] for i, j in entries] for m in matrices])
    q = np.median(np.array([r["q_unloaded"] for r in rows]), axis=0)
    geometries = [geometry(r["sweep"]) for r in rows]
    varying = sorted(k for k in geometries[0] if np.std([g.get(k, np.nan) for g in geometries]) > 0)
    x = np.array([[g[k] for k in varying] for g in geometries])
    r2 = ridge_cv_r2(x, values, args.folds, args.alpha)
    print(f"{len(rows)} reliable fits; {len(varying)} geometry parameters vary: {', '.join(varying)}")
    print(f"Qu median per cavity: {', '.join(f'{v:.0f}' for v in q)}")
    print(f"\n{'entry':>8s} {'median':>9s} {'spread':>8s} {'R^2 (held out)':>15s}  most weight on")
    table = []
    for k, (name, (i, j)) in enumerate(zip(names, entries)):
        xs = (x - x.mean(0)) / (x.std(0) + 1e-12)
        coef = np.linalg.lstsq(np.c_[xs, np.ones(len(xs))], values[:, k], rcond=None)[0][:-1]
        top = np.argsort(-np.abs(coef))[:2]
        print(f"{name:>8s} {design[i, j]:+9.4f} {spread[i, j]:8.4f} {r2[k]:15.3f}  "
              + ", ".join(f"{varying[t]} ({coef[t]:+.4f})" for t in top))
        table.append({"entry": name, "i": i, "j": j, "median": float(design[i, j]), "spread": float(spread[i, j]),
                      "r2": float(r2[k]), "top": [[varying[t], float(coef[t])] for t in top]})
    print(f"\nR^2 over the entries: median {np.median(r2):.3f}, min {r2.min():.3f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({
            "command": "python benchmarks/em_population.py " + " ".join(sys.argv[1:] if argv is None else argv),
            "fits": len(fits), "reliable": len(rows), "size": size, "folds": args.folds, "alpha": args.alpha,
            "parameters": varying, "q_unloaded": [float(v) for v in q], "wall_s": time.perf_counter() - started,
            "load_average": load, "rows": table}, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    if args.twin:
        import tomli_w

        recipe = {"description": "twin of the filter12-cst design: the median matrix of the reliable CST fits",
                  "filter": {"kind": "coupling-matrix", "preset": "none", "passband_mhz": [12705.0, 12755.0],
                             "span_mhz": 140.0, "num_points": 401, "matrix": design.round(6).tolist(),
                             "q_unloaded": [float(round(v, 1)) for v in q], "return_loss_db": 17.0}}
        # a twin is a design its screws can tune: the median of detuned units need not be one
        from tunekit.filters import CouplingMatrixFilter
        from tunekit.errors import TunekitError

        try:
            CouplingMatrixFilter(**{k: v for k, v in recipe["filter"].items() if k != "kind"})
        except (TunekitError, ValueError) as exc:
            print(f"twin not written to {args.twin}: the median matrix is not a design that meets the spec ({exc})")
            return 1
        Path(args.twin).write_text(f"# python benchmarks/em_population.py {args.fits} --twin {args.twin}\n"
                                   + tomli_w.dumps(recipe))
        print(f"twin written to {args.twin}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
