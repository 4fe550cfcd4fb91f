"""Diagnosis figures in one run: extraction accuracy and speed, the real EM sweeps, the model tuner.

    python benchmarks/bench_diagnosis.py --quick            # minutes: small batches, 10 EM files
    python benchmarks/bench_diagnosis.py                    # the reported figures
    python benchmarks/bench_diagnosis.py --sections tuner   # one section
    python benchmarks/bench_diagnosis.py --sections extraction --json benchmarks/results/diagnosis-extraction.json
    python benchmarks/bench_diagnosis.py --sections tuner --json benchmarks/results/diagnosis-tuner.json
    python benchmarks/bench_diagnosis.py --sections em --json benchmarks/results/diagnosis-em.json

``--json PATH`` also writes the figures of the sections run (the rows of the extraction and tuner
tables, the em section's summary and timings), the command and the load
average over the run (benchmarks/doc_tables.py renders docs/diagnosis.md's tables from them).

1. **extraction**: every preset (and an order-12 design), with and without coupling screws, at random
   screw positions (uniform over the range) on random units, with 0.05 dB / 0.5 deg trace noise on
   every point of S11, S21, S22 (and a fixture's phase loading, ``--fixture-phase``): per sweep the rms
   error of the topology's entries of the extracted matrix against the true one (normalised units),
   its median, p95 and share under 1e-3 and the batch's rms, beside the Cramer-Rao bound; every sweep
   fitted alone, then the batch sharing the fixture's phase loading; the residual in noise units,
   time per sweep batched and alone.
2. **em**: the 200 CST sweeps of ``../shared/data/filter12-cst/`` (12 waveguide cavities) through the
   documented command, ``tunekit diagnose FILES recipes/diagnosis/filter12-cst.toml --json``: the share
   judged reliable, S11 and S21 rms dB over the recipe's fit window, Qu, seconds per file; then two
   files alone (the same verdict), the second five times (what one file costs from the command line),
   and ``python -c "import torch"`` five times for reference; every command on one torch thread.
3. **tuner**: the model tuner on every preset with and without coupling screws, through
   ``tunekit.env.evaluation.evaluate`` (the protocol's seeded starts, held-out units):
   success rate and mean steps against the oracle's.

Everything is seeded; torch runs on one thread.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from tunekit.filters import CouplingMatrixFilter
from tunekit.filters.coupling_matrix import FilterParameterError
from tunekit.filters.extraction import NoiseModel, Topology, cramer_rao_bound, extract
from tunekit.filters.presets import PRESETS

EM_FOLDER = Path(__file__).resolve().parents[2] / "shared" / "data" / "filter12-cst"
HELD_OUT_UNITS = list(range(10_000, 10_050))


def order_12(coupling_screws: bool = False) -> CouplingMatrixFilter:
    """``cavity-12`` when the presets have it, else an explicit order-12 Chebyshev design."""
    if "cavity-12" in PRESETS:
        return CouplingMatrixFilter(preset="cavity-12", coupling_screws=coupling_screws)
    return CouplingMatrixFilter(preset="none", order=12, passband_mhz=(12700.0, 12750.0), span_mhz=100.0, num_points=301,
                                q_unloaded=12000.0, sensitivity=0.05, coupling_error=0.001, coupling_screws=coupling_screws)


def models(coupling_screws: bool | None = None) -> dict[str, CouplingMatrixFilter]:
    out = {}
    for name in PRESETS:
        params = {} if coupling_screws is None else {"coupling_screws": coupling_screws}
        try:
            out[name] = CouplingMatrixFilter(preset=name, **params)
        except FilterParameterError as exc:
            print(f"skipped {name} with {params}: {exc}")
    if "cavity-12" not in out:
        out["order-12 (explicit)"] = order_12(bool(coupling_screws))
    return out


def noisy(s: torch.Tensor, generator: torch.Generator, noise: NoiseModel) -> torch.Tensor:
    magnitude = noise.magnitude_db * math.log(10.0) / 20.0 * torch.randn(s.shape, generator=generator, dtype=torch.float64)
    phase = math.radians(noise.phase_deg) * torch.randn(s.shape, generator=generator, dtype=torch.float64)
    return s.to(torch.complex128) * torch.exp(magnitude + 1j * phase)


def fixture_loading(model: CouplingMatrixFilter, phase: tuple[float, float, float, float]) -> tuple[torch.Tensor, ...]:
    """``(e11, e21, e22)`` ``(P,)``: the port phase loading ``a1, b1, a2, b2`` of one fixture (docs/diagnosis.md)."""
    a1, b1, a2, b2 = phase
    x = (model.frequencies_mhz.double() - model.plan.centre_mhz) / model.plan.bandwidth_mhz
    return torch.exp(-1j * (a1 + b1 * x)), torch.exp(-0.5j * ((a1 + a2) + (b1 + b2) * x)), torch.exp(-1j * (a2 + b2 * x))


LOADS: list[float] = []


def load_average() -> float:
    """The 1-minute load average now (recorded for the results file)."""
    load = os.getloadavg()[0]
    LOADS.append(load)
    return load


def section_extraction(quick: bool, coupling_screws: str, fixture: tuple[float, float, float, float],
                       designs: set[str] | None = None) -> dict:
    """Prints the table; returns ``{"sweeps", "noise", "fixture_phase", "rows"}`` for ``--json``."""
    n = 16 if quick else 64
    rows: list[dict] = []
    noise = NoiseModel(0.05, 0.5)
    print(f"\n## 1. extraction: {n} sweeps per design, random screws and units, 0.05 dB / 0.5 deg noise, "
          f"fixture phase loading a1, b1, a2, b2 = {fixture}")
    print("per sweep: rms over the topology's entries of (extracted - true), normalised; 'alone': every sweep fitted "
          "by itself; 'shared': the batch shares one fixture's phase loading (extract(shared_phase=True)); "
          "'bound': the Cramer-Rao bound of that fit (rms over sweeps, share of sweeps whose bound is <= 1e-3)")
    print(f"{'design':12s} {'screws':>6s} {'N':>3s} {'P':>4s} {'fit':>6s} {'rms all':>9s} {'median':>9s} {'p95':>9s} "
          f"{'<=1e-3':>7s} {'bound':>9s} {'b<=1e-3':>7s} {'reliable':>8s} {'resid':>6s} {'ms/sweep':>9s} {'sweeps/s':>8s} {'alone s':>8s}")
    for coupling in {"both": (False, True), "off": (False,), "on": (True,)}[coupling_screws]:
        for name, model in models(coupling).items():
            if designs and name not in designs:
                continue
            generator = torch.Generator().manual_seed(7)
            units = model.units(torch.arange(n) + 5_000)
            screws = model.sample_screws(n, generator)
            truth = model.matrix(screws, units).double()
            sweep = model.measure(screws, units)
            loading = fixture_loading(model, fixture)
            s11, s21, s22 = (noisy(s, generator, noise) * e for s, e in zip((sweep.s11, sweep.s21, sweep.s22), loading))
            passband = (model.plan.f1_mhz, model.plan.f2_mhz)
            kw = dict(passband_mhz=passband, design=model.design, q_unloaded=float(model.values["q_unloaded"]), noise=noise)
            topology = Topology.of_design(model.design)
            phase = torch.tensor([fixture], dtype=torch.float64).expand(n, 4)
            for shared in (False, True):
                start = time.perf_counter()
                fit = extract(model.frequencies_mhz, s11, s21, s22, shared_phase=shared, **kw)
                batched = (time.perf_counter() - start) / n
                alone = math.nan
                if not shared:
                    start = time.perf_counter()
                    extract(model.frequencies_mhz, s11[:1], s21[:1], s22[:1], **kw)
                    alone = time.perf_counter() - start
                error = topology.values(fit.matrix) - topology.values(truth)
                rms = error.pow(2).mean(dim=1).sqrt()
                bound = cramer_rao_bound(model.frequencies_mhz, truth, passband_mhz=passband, loss=model.loss, phase=phase,
                                         topology=topology, noise=noise, held_phase=shared).pow(2).mean(dim=1).sqrt()
                row = {"design": name, "coupling_screws": coupling, "screws": model.num_screws, "order": model.order,
                       "points": model.frequencies_mhz.numel(), "fit": "shared" if shared else "alone",
                       "batch_rms": float(error.pow(2).mean().sqrt()), "median": float(rms.median()),
                       "p95": float(torch.quantile(rms, 0.95)), "under_1e3": float((rms <= 1e-3).double().mean()),
                       "bound_rms": float(bound.pow(2).mean().sqrt()), "bound_under_1e3": float((bound <= 1e-3).double().mean()),
                       "reliable": float(fit.reliable.double().mean()), "residual": float(fit.residual.median()),
                       "ms_per_sweep_batched": 1e3 * batched, "sweeps_per_s": 1.0 / batched,
                       "alone_s": None if shared else alone, "load_average": load_average()}
                rows.append(row)
                print(f"{name:12s} {model.num_screws:6d} {model.order:3d} {model.frequencies_mhz.numel():4d} "
                      f"{'shared' if shared else 'alone':>6s} {float(error.pow(2).mean().sqrt()):9.2e} "
                      f"{float(rms.median()):9.2e} {float(torch.quantile(rms, 0.95)):9.2e} {float((rms <= 1e-3).double().mean()):7.0%} "
                      f"{float(bound.pow(2).mean().sqrt()):9.2e} {float((bound <= 1e-3).double().mean()):7.0%} "
                      f"{float(fit.reliable.double().mean()):8.0%} {float(fit.residual.median()):6.2f} {1e3 * batched:9.1f} "
                      f"{1.0 / batched:8.1f} {alone:8.2f}", flush=True)
                if not shared and float((bound <= 1e-3).double().mean()) < 1.0:
                    # what trades off with the couplings: the bound with one group of unknowns known
                    parts = []
                    for label, known, held in (("delays", ("delays",), False), ("phase loading", (), True), ("Qu", ("loss",), False)):
                        b = cramer_rao_bound(model.frequencies_mhz, truth, passband_mhz=passband, loss=model.loss, phase=phase,
                                             topology=topology, noise=noise, held_phase=held, known=known).pow(2).mean(dim=1).sqrt()
                        parts.append(f"{label} known {float(b.pow(2).mean().sqrt()):.2e} ({float((b <= 1e-3).double().mean()):.0%})")
                    per_entry = cramer_rao_bound(model.frequencies_mhz, truth, passband_mhz=passband, loss=model.loss, phase=phase,
                                                 topology=topology, noise=noise).pow(2).mean(dim=0).sqrt()
                    row["bound_with_known"] = parts
                    row["bound_per_entry"] = {k: float(v) for k, v in zip(topology.names(), per_entry)}
                    print(f"{'':12s} bound with {', '.join(parts)}; per entry "
                          + ", ".join(f"{k} {float(v):.1e}" for k, v in zip(topology.names(), per_entry)), flush=True)
    return {"sweeps": n, "noise": {"magnitude_db": noise.magnitude_db, "phase_deg": noise.phase_deg},
            "fixture_phase": list(fixture), "rows": rows}


def _median_run(command: list[str], repeats: int, env: dict[str, str]) -> tuple[list[float], subprocess.CompletedProcess]:
    """The wall seconds of ``repeats`` runs of ``command`` (and the last run's result)."""
    seconds = []
    for _ in range(repeats):
        started = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, env=env)
        seconds.append(time.perf_counter() - started)
    return seconds, done


def section_em(quick: bool, out: Path, num_files: int = 0, recipe: str = "recipes/diagnosis/filter12-cst.toml",
               repeats: int = 5) -> dict:
    """The documented command on the CST files, as a user runs it: one batched call on the folder (or
    the first ``num_files``), its JSON read back; then two files alone, to show a file's verdict
    does not depend on the others, the middle one ``repeats`` times for what one file costs from the
    command line, and ``python -c "import torch"`` as often for reference. Every command runs as a user
    runs it, with torch's own thread count (``threads`` in the result). Prints the figures; returns them
    for ``--json``."""
    import statistics

    env = {key: value for key, value in os.environ.items() if key not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    threads = int(subprocess.run([sys.executable, "-c", "import torch; print(torch.get_num_threads())"], env=env,
                                 capture_output=True, text=True).stdout.strip() or 0)
    files = folder = sorted(EM_FOLDER.glob("*.s2p"))
    if num_files or quick:
        files = files[: num_files or 10]
    out.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-m", "tunekit.cli", "diagnose", *map(str, files), recipe, "--json", "--out", str(out / "em")]
    load_average()
    started = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - started
    load_average()
    if done.returncode not in (0, 1):
        raise SystemExit(f"tunekit diagnose failed ({done.returncode}): {done.stderr[-2000:]}")
    rows = json.loads(done.stdout[: done.stdout.rindex("]") + 1])
    rows = rows if isinstance(rows, list) else [rows]
    reliable = [r for r in rows if r["reliable"]]
    s11 = sorted(r["s11_rms_db"] for r in rows)
    s21 = sorted(r["s21_rms_db"] for r in rows)
    q = sorted(statistics.fmean(r["q_unloaded"]) for r in rows)
    p90 = lambda v: v[int(0.9 * (len(v) - 1))]  # noqa: E731
    fit_seconds = statistics.fmean(r["seconds"] for r in rows)
    print(f"\n## 2. em: `tunekit diagnose <{len(files)} files> {recipe} --json`, {wall:.0f} s wall "
          f"({wall / len(files):.2f} s per file with start-up; fits {fit_seconds:.2f} s per file)")
    print(f"reliable {len(reliable)} of {len(rows)} ({100 * len(reliable) / len(rows):.0f} %); residual median "
          f"{statistics.median(r['residual_noise_units'] for r in rows):.2f}")
    print(f"S11 rms dB over the window: median {statistics.median(s11):.3f}, p90 {p90(s11):.3f}, max {s11[-1]:.3f}")
    print(f"S21 rms dB over the window: median {statistics.median(s21):.3f}, p90 {p90(s21):.3f}, max {s21[-1]:.3f}")
    print(f"Qu (mean over cavities) median {statistics.median(q):.0f}, p10 {q[len(q) // 10]:.0f}, p90 {p90(q):.0f}; "
          f"starts kept: {sum(r['start'] == 'rational' for r in rows)} rational, {sum(r['start'] == 'design' for r in rows)} design")
    (out / "em.json").write_text(json.dumps(rows))
    alone_rows = []
    for k in (0, len(rows) // 2):
        seconds, alone = _median_run([sys.executable, "-m", "tunekit.cli", "diagnose", str(files[k]), recipe, "--json"],
                                     repeats if k else 1, env)
        load_average()
        single = json.loads(alone.stdout[: alone.stdout.rindex("}") + 1])
        same = single["reliable"] == rows[k]["reliable"] and abs(single["s11_rms_db"] - rows[k]["s11_rms_db"]) < 1e-6
        alone_rows.append({"file": files[k].name, "runs": len(seconds), "wall_s": seconds, "fit_s": single["seconds"],
                           "reliable": single["reliable"], "s11_rms_db": single["s11_rms_db"],
                           "s21_rms_db": single["s21_rms_db"], "same_as_batch": same})
        print(f"{files[k].name} alone: {statistics.median(seconds):.1f} s from the command line (median of {len(seconds)}; "
              f"the fit {single['seconds']:.1f} s), verdict {'reliable' if single['reliable'] else 'not reliable'}, "
              f"S11 rms {single['s11_rms_db']:.3f} dB ({'the same as in the batch' if same else 'DIFFERENT from the batch'})")
    import_s, _ = _median_run([sys.executable, "-c", "import torch"], repeats, env)
    load_average()
    print(f'python -c "import torch": {statistics.median(import_s):.1f} s (median of {repeats})')
    return {"diagnose": f"tunekit diagnose FILES {recipe} --json --out DIR/em", "files": len(files), "folder_files": len(folder),
            "threads": threads, "batch": {"wall_s": wall, "fit_s_mean": fit_seconds},
            "reliable": len(reliable), "residual_median": statistics.median(r["residual_noise_units"] for r in rows),
            "s11_rms_db": {"median": statistics.median(s11), "p90": p90(s11), "max": s11[-1]},
            "s21_rms_db": {"median": statistics.median(s21), "p90": p90(s21), "max": s21[-1]},
            "q_unloaded_mean_median": statistics.median(q),
            "starts": {"rational": sum(r["start"] == "rational" for r in rows), "design": sum(r["start"] == "design" for r in rows)},
            "files_s21_over_3db": [{"file": Path(r["sweep"]).name, "s11_rms_db": r["s11_rms_db"], "s21_rms_db": r["s21_rms_db"]}
                                   for r in rows if r["s21_rms_db"] > 3.0],
            "alone": alone_rows, "import_torch_s": import_s}


def section_tuner(quick: bool, designs: set[str] | None, coupling_screws: str) -> dict:
    """Prints the table; returns ``{"episodes", "eval_seed", "unit_seeds", "step", "max_steps", "rows"}`` for ``--json``."""
    from tunekit.agents.model_tuner import ModelTuner
    from tunekit.env.tuning_env import TuningEnv
    from tunekit.env.build import env_info_of
    from tunekit.env.evaluation import evaluate
    from tunekit.observations import S11Db

    episodes = 20 if quick else 100
    print(f"\n## 3. model tuner: {episodes} episodes per design (eval seed 12345, {len(HELD_OUT_UNITS)} held-out units "
          f"{HELD_OUT_UNITS[0]}..{HELD_OUT_UNITS[-1]}), step 0.25, max 60 steps")
    print(f"{'design':22s} {'screws':>6s} {'success':>8s} {'steps':>6s} {'oracle':>7s} {'ratio':>6s} {'per-ep':>7s} {'s':>6s}")
    rows: list[dict] = []
    for coupling in {"both": (False, True), "off": (False,), "on": (True,)}[coupling_screws]:
        for name, model in models(coupling).items():
            if designs and name not in designs:
                continue
            env = TuningEnv(model, S11Db(), {}, {"num_envs": episodes, "max_steps": 60})
            agent = ModelTuner()
            agent.setup(env_info_of(env), seed=0)
            start = time.perf_counter()
            result = evaluate(env, agent, {"episodes": episodes, "num_envs": episodes, "unit_seeds": HELD_OUT_UNITS})
            seconds = time.perf_counter() - start
            ratio = result.steps_all_mean / result.oracle_steps_mean
            print(f"{name:22s} {model.num_screws:6d} {result.success_rate:8.1%} {result.steps_all_mean:6.2f} "
                  f"{result.oracle_steps_mean:7.2f} {ratio:6.2f} {result.steps_over_oracle_mean:7.2f} {seconds:6.0f}")
            rows.append({"design": name, "coupling_screws": coupling, "screws": model.num_screws,
                         "sensitivity": float(model.values["sensitivity"]), "success_rate": float(result.success_rate),
                         "mean_steps": float(result.steps_all_mean), "mean_oracle_steps": float(result.oracle_steps_mean),
                         "ratio": float(ratio), "per_episode": float(result.steps_over_oracle_mean), "seconds": seconds,
                         "load_average": load_average()})
    return {"episodes": episodes, "eval_seed": 12345, "unit_seeds": [HELD_OUT_UNITS[0], HELD_OUT_UNITS[-1]],
            "step": 0.25, "max_steps": 60, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small batches (minutes)")
    parser.add_argument("--sections", default="extraction,em,tuner", help="comma-separated: extraction, em, tuner")
    parser.add_argument("--out", default="benchmarks/out/diagnosis", help="folder for the EM plots")
    parser.add_argument("--designs", default="", help="extraction and tuner: only these designs (comma-separated preset names)")
    parser.add_argument("--coupling-screws", choices=("both", "off", "on"), default="both",
                        help="extraction and tuner: without coupling screws, with them, or both")
    parser.add_argument("--em-files", type=int, default=0, help="em: the first this many files (0: all)")
    parser.add_argument("--fixture-phase", default="0,0,0,0",
                        help="extraction: the fixture's port phase loading a1,b1,a2,b2 (rad) on every simulated sweep")
    parser.add_argument("--json", default=None,
                        help="also write the sections' figures here (benchmarks/doc_tables.py renders the tables from them)")
    args = parser.parse_args()
    started = time.perf_counter()
    load_average()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    np.random.seed(0)
    sections = {s.strip() for s in args.sections.split(",")}
    print(f"bench_diagnosis ({'quick' if args.quick else 'full'}), torch {torch.__version__}, 1 thread")
    results: dict = {}
    if "extraction" in sections:
        results["extraction"] = section_extraction(args.quick, args.coupling_screws,
                                                   tuple(float(v) for v in args.fixture_phase.split(",")),
                                                   {d.strip() for d in args.designs.split(",") if d.strip()} or None)
    if "em" in sections:
        results["em"] = section_em(args.quick, Path(args.out), args.em_files)
    if "tuner" in sections:
        results["tuner"] = section_tuner(args.quick, {d.strip() for d in args.designs.split(",") if d.strip()} or None,
                                         args.coupling_screws)
    wall = time.perf_counter() - started
    load_average()
    print(f"\n{wall:.0f} s wall, load average (1 minute) {min(LOADS):.1f}-{max(LOADS):.1f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({
            "command": "python benchmarks/bench_diagnosis.py " + " ".join(sys.argv[1:]),
            "quick": args.quick, "torch": torch.__version__, "threads": torch.get_num_threads(), "cpus": os.cpu_count(),
            "wall_s": wall, "load_average": {"min": min(LOADS), "max": max(LOADS), "mean": sum(LOADS) / len(LOADS)},
            **results}, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
