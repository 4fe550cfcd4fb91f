"""Diagnosis figures in one run: extraction accuracy and speed, the real EM sweeps, the model tuner.

    python benchmarks/bench_diagnosis.py --quick            # minutes: small batches, 10 EM files
    python benchmarks/bench_diagnosis.py                    # the reported figures
    python benchmarks/bench_diagnosis.py --sections tuner   # one section

1. **extraction**: every preset (and an order-12 design), with and without coupling screws, at random
   screw positions (uniform over the range) on random units, with 0.05 dB / 0.5 deg trace noise on
   every point of S11, S21, S22 (and a fixture's phase loading, ``--fixture-phase``): per sweep the rms
   error of the topology's entries of the extracted matrix against the true one (normalised units),
   its median, p95 and share under 1e-3 and the batch's rms, beside the Cramer-Rao bound; every sweep
   fitted alone, then the batch sharing the fixture's phase loading; the residual in noise units,
   time per sweep batched and alone.
2. **em**: the 200 CST sweeps of ``../shared/data/filter12-cst/`` (12 waveguide cavities, folded with
   cross couplings 2-11, 3-10, 4-9, 5-8): the extracted model's S11 and S21 against the EM data
   over the whole sweep (rms and worst dB error, both on the full 1001-point grid), plots for a few files.
3. **tuner**: the model tuner on every preset with and without coupling screws, through
   ``tunekit.env.evaluation.evaluate`` (the protocol's seeded starts, held-out units):
   success rate and mean steps against the oracle's.

Everything is seeded; torch runs on one thread.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from tunekit.filters import CouplingMatrixFilter
from tunekit.filters.coupling_matrix import FilterParameterError
from tunekit.filters.extraction import NoiseModel, Topology, cramer_rao_bound, extract, measured_response
from tunekit.filters.presets import PRESETS

EM_FOLDER = Path(__file__).resolve().parents[2] / "shared" / "data" / "filter12-cst"
EM_PASSBAND_MHZ = (12705.0, 12755.0)  # where the median |S21| of the files is above -20 dB
EM_CROSS = [(2, 11), (3, 10), (4, 9), (5, 8)]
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


def section_extraction(quick: bool, coupling_screws: str, fixture: tuple[float, float, float, float],
                       designs: set[str] | None = None) -> None:
    n = 16 if quick else 64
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
                    print(f"{'':12s} bound with {', '.join(parts)}; per entry "
                          + ", ".join(f"{k} {float(v):.1e}" for k, v in zip(topology.names(), per_entry)), flush=True)


def section_em(quick: bool, out: Path, offsets: tuple[float, ...] = (0.0,), num_files: int = 0) -> None:
    from tunekit.filters.diagnose import read_touchstone, plot_fit
    from tunekit.filters.base import Sweep

    files = sorted(EM_FOLDER.glob("*_Sprms.s2p"))
    if not files:
        print(f"\n## 2. em: no files in {EM_FOLDER}; skipped")
        return
    files = files[:10] if quick else files[: num_files or None]
    design_model = CouplingMatrixFilter(preset="none", order=12, passband_mhz=EM_PASSBAND_MHZ, design_return_loss_db=20.0,
                                        return_loss_db=17.0, q_unloaded=20000.0, span_mhz=140.0, num_points=401)
    topology = Topology.of_design(design_model.design, EM_CROSS)
    sweeps = [read_touchstone(p) for p in files]
    f = sweeps[0].frequencies_mhz
    s11, s21, s22 = (torch.cat([getattr(s, k) for s in sweeps]) for k in ("s11", "s21", "s22"))
    every = slice(None, None, 5)  # fit on a fifth of the 1001 points (201), judge on all of them
    noise = NoiseModel(0.05, 0.5)
    print(f"\n## 2. em: {len(files)} CST sweeps, order-12 folded topology ({len(topology.entries)} entries: chain "
          f"+ cross {', '.join(f'{i}-{j}' for i, j in EM_CROSS)}), passband {EM_PASSBAND_MHZ[0]:g}-{EM_PASSBAND_MHZ[1]:g} MHz, "
          f"starts: the design with its resonators shifted by {', '.join(f'{o:g}' for o in offsets)}")
    start = time.perf_counter()
    kw = dict(passband_mhz=EM_PASSBAND_MHZ, design=design_model.design, q_unloaded=20000.0, topology=topology, noise=noise,
              iterations=40)

    def fit_rows(index, restarts, **extra):
        parts = [extract(f[every], s11[index[i : i + 16], every], s21[index[i : i + 16], every], s22[index[i : i + 16], every],
                         **kw, **{k: v[i : i + 16] for k, v in extra.items()}, restarts=restarts)
                 for i in range(0, len(index), 16)]
        return (torch.cat([getattr(p, name) for p in parts]) for name in ("matrix", "loss", "phase", "residual"))

    # pass 1: every file from the design, its resonators shifted together by each of ``offsets``
    # (normalised units: a frequency-offset scan), the best fit kept
    design = torch.as_tensor(design_model.design, dtype=torch.float64)
    resonators = torch.arange(1, design.shape[0] - 1)
    matrix = loss = phase = residual = None
    for offset in offsets:
        shifted = design.clone()
        shifted[resonators, resonators] += offset
        fitted = fit_rows(torch.arange(len(files)), 0, start=shifted.expand(len(files), -1, -1))
        if residual is None:
            matrix, loss, phase, residual = fitted
            continue
        m1, l1, p1, r1 = fitted
        better = r1 < residual
        matrix[better], loss[better], phase[better], residual[better] = m1[better], l1[better], p1[better], r1[better]
    # pass 2: the files the design start left in a local minimum start again from the best fits of
    # the population (neighbouring geometries of one design: their matrix, Q and phase loading)
    for donor in torch.argsort(residual)[:2].tolist():
        bad = (residual > 3.0).nonzero().flatten()
        bad = bad[bad != donor]
        if bad.numel() == 0:
            break
        k = bad.numel()
        m2, l2, p2, r2 = fit_rows(bad, 0, start=matrix[donor].expand(k, -1, -1), start_phase=phase[donor].expand(k, -1),
                                  start_loss=loss[donor].expand(k, -1))
        better = r2 < residual[bad]
        idx = bad[better]
        matrix[idx], loss[idx], phase[idx], residual[idx] = m2[better], l2[better], p2[better], r2[better]
    seconds = time.perf_counter() - start
    fit = SimpleNamespace(matrix=matrix, loss=loss, phase=phase)  # what measured_response reads
    m11, m21, _ = measured_response(fit, f, EM_PASSBAND_MHZ)
    db = lambda s: 20.0 * torch.log10(s.abs().clamp_min(1e-12))  # noqa: E731
    inband = (f >= EM_PASSBAND_MHZ[0]) & (f <= EM_PASSBAND_MHZ[1])
    rows = []
    for name, model_s, data_s in (("S11", m11, s11), ("S21", m21, s21)):
        diff = (db(model_s) - db(data_s)).abs()
        rows.append((name, diff.pow(2).mean(dim=1).sqrt(), diff.amax(dim=1), diff[:, inband].pow(2).mean(dim=1).sqrt(),
                     (model_s - data_s).abs().amax(dim=1)))
    print(f"fit time {seconds / len(files):.1f} s per file; residual (noise units) median {float(residual.median()):.1f}, "
          f"{int((residual <= 3).sum())} of {len(files)} within 3 x noise")
    print(f"{'curve':6s} {'rms dB (median, p90)':>22s} {'worst dB (median, max)':>24s} {'in-band rms dB (median)':>24s} {'max |dS| (median)':>18s}")
    for name, rms, worst, rms_in, dabs in rows:
        print(f"{name:6s} {float(rms.median()):10.2f} {float(torch.quantile(rms, 0.9)):10.2f} "
              f"{float(worst.median()):12.2f} {float(worst.max()):11.2f} {float(rms_in.median()):24.2f} {float(dabs.median()):18.4f}")
    q = (1.0 / (design_model.plan.fractional_bandwidth * loss.clamp_min(1e-12)))[:, 0]
    print(f"fitted Qu median {float(q.median()):.0f} (p10 {float(torch.quantile(q, 0.1)):.0f}, p90 {float(torch.quantile(q, 0.9)):.0f})")
    out.mkdir(parents=True, exist_ok=True)
    order = torch.argsort(rows[0][1])
    for label, k in (("best", int(order[0])), ("median", int(order[len(order) // 2])), ("worst", int(order[-1]))):
        measured = Sweep(f, s11[k : k + 1], s21[k : k + 1], s22[k : k + 1])
        model_sweep = Sweep(f, m11[k : k + 1], m21[k : k + 1])
        path = plot_fit(measured, model_sweep, None, out / f"em_{label}_{files[k].stem}.png",
                        title=f"{files[k].name} ({label}): rms S11 {float(rows[0][1][k]):.2f} dB, S21 {float(rows[1][1][k]):.2f} dB")
        print(f"plot ({label}): {path}")


def section_tuner(quick: bool, designs: set[str] | None, coupling_screws: str) -> None:
    from tunekit.agents.model_tuner import ModelTuner
    from tunekit.env.tuning_env import TuningEnv
    from tunekit.env.build import env_info_of
    from tunekit.env.evaluation import evaluate
    from tunekit.observations import S11Db

    episodes = 20 if quick else 100
    print(f"\n## 3. model tuner: {episodes} episodes per design (eval seed 12345, {len(HELD_OUT_UNITS)} held-out units "
          f"{HELD_OUT_UNITS[0]}..{HELD_OUT_UNITS[-1]}), step 0.25, max 60 steps")
    print(f"{'design':22s} {'screws':>6s} {'success':>8s} {'steps':>6s} {'oracle':>7s} {'ratio':>6s} {'per-ep':>7s} {'s':>6s}")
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small batches (minutes)")
    parser.add_argument("--sections", default="extraction,em,tuner", help="comma-separated: extraction, em, tuner")
    parser.add_argument("--out", default="benchmarks/out/diagnosis", help="folder for the EM plots")
    parser.add_argument("--designs", default="", help="extraction and tuner: only these designs (comma-separated preset names)")
    parser.add_argument("--coupling-screws", choices=("both", "off", "on"), default="both",
                        help="extraction and tuner: without coupling screws, with them, or both")
    parser.add_argument("--em-offsets", default="0",
                        help="em: start from the design with every resonator shifted by each of these (normalised), best kept")
    parser.add_argument("--em-files", type=int, default=0, help="em: the first this many files (0: all)")
    parser.add_argument("--fixture-phase", default="0,0,0,0",
                        help="extraction: the fixture's port phase loading a1,b1,a2,b2 (rad) on every simulated sweep")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    np.random.seed(0)
    sections = {s.strip() for s in args.sections.split(",")}
    print(f"bench_diagnosis ({'quick' if args.quick else 'full'}), torch {torch.__version__}, 1 thread")
    if "extraction" in sections:
        section_extraction(args.quick, args.coupling_screws, tuple(float(v) for v in args.fixture_phase.split(",")),
                           {d.strip() for d in args.designs.split(",") if d.strip()} or None)
    if "em" in sections:
        section_em(args.quick, Path(args.out), tuple(float(v) for v in args.em_offsets.split(",")), args.em_files)
    if "tuner" in sections:
        section_tuner(args.quick, {d.strip() for d in args.designs.split(",") if d.strip()} or None, args.coupling_screws)


if __name__ == "__main__":
    main()
