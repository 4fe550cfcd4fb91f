"""Identification on foreign physics, and the model tuner with the preset vs with the identified twin.

    python benchmarks/bench_identify.py identify [--presets paper-4,chebyshev-6] [--seeds 1,2,3] [--json out.json]
    python benchmarks/bench_identify.py tune [--presets paper-4,chebyshev-6] [--units 10] [--json out.json]
    python benchmarks/bench_identify.py population [--presets paper-4,chebyshev-6] [--units 5] [--json out.json]

``identify``: for each preset (chebyshev-6 with its coupling screws) and each mismatch of the served
unit's physics against the recipe's (``MISMATCHES``: a stronger depth law and bite, leakage,
loading, parasitic couplings, waveguide dispersion, a port phase and delay), on ``--seeds`` units of
the served physics standing at ``z* + N(0, 0.6)`` on the loopback bench (SCPI + GRBL over TCP),
``identify_bench`` pokes the unit and fits the twin. Printed: measurements (pokes) and moves, the
per-screw Jacobian error against the served unit's truth (``||J_k - J_k*|| / ||J_k*||`` over the
matrix, max and median over screws), the twin's S11 error on the held-out joint pokes (rms dB) and
the verdict (a refusal names its reason).

``tune``: the served physics with every mismatch at once (and the fixture), the twin identified
once on one unit over the loopback bench, then ``model-tuner`` on ``--units`` other held-out units
at ``z* + N(0, 0.6)`` (in process, the served physics as the environment's filter and the fixture
as its bench effects) with the recipe's preset as its model vs the twin; against the oracle that
knows the served units' z*. Moves: tuning steps, and with the twin also plus the identification's
moves (the twin identified on this very unit's design once: a per-unit worst case).

``population``: ``--units`` units of the served physics with the stronger screw law of ``MISMATCHES``,
a fixture and a spread of Qu over units (``q_spread`` 0.1), each identified on the loopback bench (a
unit refused is said and left out), then ``population_twin``:
the spreads the twin reads off the units against the same statistic of the served units' own
manufacturing draws (``sensitivity``, ``q_scale``), the truth it should find.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

os.environ.setdefault("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", "1")

RECIPES = {"paper-4": {"preset": "paper-4"}, "chebyshev-6": {"preset": "chebyshev-6", "coupling_screws": True}}
# each mismatch: served filter options, the loopback fixture (deg, ns), identification settings
MISMATCHES = {
    "paper-4": {
        "screw law": ({"nonlinearity": 0.15, "sensitivity": 0.5}, None, {}),
        "leakage": ({"leakage": 0.05, "sensitivity": 0.4}, None, {}),  # 0.05 alone leaves the low corner near-tuned
        "parasitic": ({"parasitic_coupling": 0.01}, None, {"couplings": ["1-3", "2-4", "1-4"]}),
        "dispersion": ({"dispersion_cutoff_mhz": 500.0}, None, {"dispersion": True}),
        "port delay": ({}, (10.0, 0.05), {}),
    },
    "chebyshev-6": {
        "screw law": ({"nonlinearity": 0.1, "sensitivity": 0.2}, None, {}),
        "leakage": ({"leakage": 0.05}, None, {}),
        "loading": ({"loading": 0.6}, None, {}),
        "parasitic": ({"parasitic_coupling": 0.01}, None, {"couplings": ["1-3", "2-4", "3-5", "4-6"]}),
        "dispersion": ({"dispersion_cutoff_mhz": 1000.0}, None, {"dispersion": True}),
        "port delay": ({}, (10.0, 0.05), {}),
    },
}
ALL_AT_ONCE = {
    "paper-4": ({"nonlinearity": 0.15, "sensitivity": 0.5, "leakage": 0.05}, (10.0, 0.05)),
    "chebyshev-6": ({"nonlinearity": 0.1, "sensitivity": 0.2, "leakage": 0.05, "loading": 0.6}, (10.0, 0.05)),
}
SIGMA = 0.6  # starts at z* + N(0, SIGMA) (--sigma)


@contextmanager
def loopback_bench(served, unit: int, start: np.ndarray, fixture):
    """``(bench, loop)``: a connected bench on a loopback serving unit ``unit`` of ``served`` from ``start``
    (behind ``fixture``, a ``(port phase deg, delay ns)`` or None), its journal in a temporary folder; the
    bench is closed on the way out."""
    from tunekit.hardware.loopback import LoopbackBench

    with tempfile.TemporaryDirectory() as tmp, LoopbackBench(filter_model=served, unit_seed=unit, start=start,
                                                            lifetime_s=900) as loop:
        if fixture:
            loop.unit.fixture = fixture
        bench = loop.bench(fsync=False, touchstone=False, journal=str(Path(tmp) / "journal"))
        bench.resolve_spec()
        bench.connect()
        try:
            yield bench, loop
        finally:
            bench.close()


def near_tune(model, unit: int, seed: int) -> np.ndarray:
    import torch

    tuned = model.tuned_screws(model.units(torch.tensor([unit])))[0].numpy()
    low, high = model.screw_low.numpy() + 0.6, model.screw_high.numpy() - 0.6
    return np.clip(tuned + SIGMA * np.random.default_rng(seed).standard_normal(tuned.shape), low, high)


def identify_once(preset: str, options: dict, fixture, settings: dict, unit: int, seed: int,
                  physics: str = "coupling-matrix", recipe_options: dict | None = None) -> dict:
    """Identify unit ``unit`` of the served physics (``coupling-matrix`` with ``options``, or ``combline``: the
    second physics of that design, ``options`` its parameters) against the recipe's coupling-matrix preset."""
    from tunekit.filters.combline import ComblineFilter
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter
    from tunekit.procedures.identification import IdentificationError, IdentifySettings, identify_bench, screw_rates

    from tunekit.filters.coupling_matrix import FilterParameterError

    recipe_table = {**RECIPES[preset], **(recipe_options or {})}  # the recipe's [filter] (--recipe-set)
    recipe = CouplingMatrixFilter(**recipe_table, dtype="float64")
    row = {"preset": preset, "unit": unit, "physics": physics}
    try:
        served = (ComblineFilter(preset=preset, dtype="float64", **options) if physics == "combline" else
                  CouplingMatrixFilter(**RECIPES[preset], dtype="float64", **options))
    except FilterParameterError as exc:  # the served physics itself fails the model's checks: no unit to serve
        return {**row, "verdict": f"served physics refused: {str(exc)[:120]}"}
    start = near_tune(served, unit, seed)
    started = time.perf_counter()
    with loopback_bench(served, unit, start, fixture) as (bench, loop):
        try:
            result = identify_bench(bench, recipe, {"kind": "coupling-matrix", **recipe_table},
                                    IdentifySettings(**settings))
            error = None
        except IdentificationError as exc:
            result, error = getattr(exc, "identification", None), exc
        # the combline circuit has no coupling matrix: no per-screw Jacobian truth to compare with
        truth = screw_rates(served, loop.unit.units, start) if physics != "combline" else None
    row["seconds"] = round(time.perf_counter() - started, 1)
    row["verdict"] = "explained" if error is None else f"refused ({type(error).__name__}): {str(error)[:160]}"
    if error is not None:
        row["error_text"] = str(error)
    if result is not None:
        r = result.report
        row.update(measurements=r["measurements"], moves=r.get("moves"), held_out_s11_rms_db=r["held_out_s11_rms_error_db"],
                   fit_s11_rms_db=r["fit_s11_rms_error_db"], twin=result.twin)
        if truth is not None:
            m = truth.shape[0]
            err = np.linalg.norm((result.rates - truth).reshape(m, -1), axis=1) / np.linalg.norm(truth.reshape(m, -1), axis=1)
            row.update(jacobian_error_max=float(err.max()), jacobian_error_median=float(np.median(err)))
    return row


def add_identification_options(parser) -> None:
    """The options of a combline identification, shared with ``bench_foreign_physics.py --identify``."""
    parser.add_argument("--coupling", nargs="*", default=[], help="combline identification: parasitic couplings to fit (i-j)")
    parser.add_argument("--model-tolerance", type=float, default=0.0,
                        help="combline identification: what the coupling matrix may leave unexplained per point, linear |dS|")
    parser.add_argument("--dispersion", action="store_true", help="combline identification: fit dispersion_slope")
    parser.add_argument("--recipe-set", action="append", default=[], metavar="KEY=VALUE",
                        help="a [filter] option of the recipe identified against (offset_spread=0.1); repeatable")


def identification_settings(args) -> dict:
    """The ``[diagnosis]``-style settings those options ask for."""
    return {**({"dispersion": True} if args.dispersion else {}), **({"couplings": args.coupling} if args.coupling else {}),
            **({"model_tolerance": args.model_tolerance} if args.model_tolerance else {})}


def recipe_options(args) -> dict:
    """``--recipe-set KEY=VALUE`` (TOML values): the recipe's [filter] options the twin starts from."""
    import tomllib

    return {k.strip(): tomllib.loads(f"v = {v}")["v"] for k, _, v in (o.partition("=") for o in args.recipe_set)}


def run_identify(args) -> list[dict]:
    rows = []
    if args.physics == "combline":  # the second physics, as served: its own spread, no mismatch knobs
        for preset in args.presets:
            for seed in args.seeds:
                settings = identification_settings(args)
                row = identify_once(preset, {}, None, settings, 1000 + seed, seed, physics="combline",
                                    recipe_options=recipe_options(args))
                row["mismatch"] = "combline" + (" --dispersion" if args.dispersion else "") + "".join(f" --coupling {c}" for c in args.coupling)
                row.pop("twin", None)
                rows.append(row)
                print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    for preset in args.presets if args.physics != "combline" else []:
        from tunekit.filters.coupling_matrix import CouplingMatrixFilter

        recipe = CouplingMatrixFilter(**RECIPES[preset], dtype="float64")
        for name, (options, fixture, settings) in MISMATCHES[preset].items():
            if args.mismatches and name not in args.mismatches:
                continue
            for seed in args.seeds:
                row = identify_once(preset, options, fixture, settings, 1000 + seed, seed)
                # what the served physics differs in, for the docs' table (benchmarks/doc_tables.py)
                row.update(mismatch=name, seed=seed, recipe=RECIPES[preset], screws=recipe.num_screws, served_options=options,
                           recipe_values={k: recipe.values.get(k) for k in options}, fixture=fixture, settings=settings,
                           load_average=os.getloadavg()[0])
                row.pop("twin", None)
                rows.append(row)
                print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    print("\n| preset | mismatch | seed | measurements | moves | Jacobian error max / median | held-out S11 rms dB | verdict |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        jac = (f"{100 * r['jacobian_error_max']:.2f} / {100 * r['jacobian_error_median']:.2f} %"
               if "jacobian_error_max" in r else "-")
        s11 = f"{r['held_out_s11_rms_db']:.3f}" if r.get("held_out_s11_rms_db") is not None else "-"
        print(f"| {r['preset']} | {r['mismatch']} | {r['unit'] - 1000} | {r.get('measurements', '-')} | {r.get('moves', '-')} "
              f"| {jac} | {s11} | {r['verdict'][:90]} |")
    return rows


def tune_units(preset: str, model_of_agent, served, fixture, seeds: list[int], max_steps: int) -> dict:
    import dataclasses

    import torch

    from tunekit.agents.model_tuner import ModelTuner
    from tunekit.env.build import env_info_of
    from tunekit.env.tuning_env import TuningEnv
    from tunekit.observations.s11 import S11Db
    from tunekit.rewards.terms import Goal

    class NearTune(TuningEnv):
        def _draw_starts(self, env_ids, episodes):
            tuned = self.filter.tuned_screws(self.units[env_ids - self.first_env_id]).double().cpu().numpy()
            out = [near_tune_from(tuned[i], int(self.unit_seeds[int(e) - self.first_env_id]), self.screw_low.numpy(),
                                  self.screw_high.numpy()) for i, e in enumerate(env_ids.tolist())]
            return torch.as_tensor(np.stack(out), dtype=self.dtype)

    env = NearTune(served, S11Db(), {"goal": (1.0, Goal())}, {"num_envs": len(seeds), "max_steps": max_steps,
                                                               "randomize_units": False},
                   unit_seeds=seeds, auto_reset=False, seed=1)
    oracle = env.oracle_steps().cpu().numpy()
    agent = ModelTuner()
    agent.setup(dataclasses.replace(env_info_of(env), filter_model=model_of_agent), 1)
    agent.reset(torch.arange(len(seeds)))
    obs = env.get_observations()
    for _ in range(max_steps):
        obs, _, _, _ = env.step(agent.act(obs))
        if bool(env.finished.all()):
            break
    stats = env.episode_stats()
    return {"success": stats["success"].cpu().numpy().astype(bool), "steps": stats["steps"].cpu().numpy(),
            "oracle": oracle}


def near_tune_from(tuned: np.ndarray, unit: int, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    return np.clip(tuned + SIGMA * np.random.default_rng(unit).standard_normal(tuned.shape), low + 0.6, high - 0.6)


def run_tune(args) -> list[dict]:
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter
    from tunekit.procedures.identification import _build_filter

    rows = []
    for preset in args.presets:
        options, fixture = ALL_AT_ONCE[preset]
        ident = identify_once(preset, options, fixture, {}, 1001, 1)
        print(json.dumps({k: v for k, v in ident.items() if k != "twin"}), flush=True)
        bench = {"port_phase_deg": [fixture[0]] * 2, "cable_delay_ns": [fixture[1]] * 2}
        served = CouplingMatrixFilter(**RECIPES[preset], dtype="float64", **options, bench=bench)
        seeds = list(range(2000, 2000 + args.units))
        agents = {"preset": CouplingMatrixFilter(**RECIPES[preset], dtype="float64")}
        if "twin" in ident:
            agents["twin"] = _build_filter({**ident["twin"], "dtype": "float64"})
        for label, model in agents.items():
            started = time.perf_counter()
            out = tune_units(preset, model, served, fixture, seeds, args.max_steps)
            ok = out["success"]
            steps = out["steps"].astype(float)
            oracle = out["oracle"].astype(float)
            row = {"preset": preset, "model": label, "tuned": int(ok.sum()), "units": len(seeds),
                   "moves_mean": float(steps[ok].mean()) if ok.any() else None,
                   "moves_all_mean": float(np.where(ok, steps, args.max_steps).mean()),
                   "oracle_mean": float(oracle.mean()),
                   "over_oracle_median": float(statistics.median((steps[ok] / np.maximum(oracle[ok], 1)).tolist())) if ok.any() else None,
                   "identification_moves": ident.get("moves") if label == "twin" else 0,
                   "recipe": RECIPES[preset], "identification": {k: ident.get(k) for k in (
                       "verdict", "measurements", "moves", "jacobian_error_max", "jacobian_error_median",
                       "held_out_s11_rms_db", "fit_s11_rms_db", "seconds")},
                   "seconds": round(time.perf_counter() - started, 1), "load_average": os.getloadavg()[0]}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| preset | model tuner's model | tuned | moves (mean, tuned units) | + identification moves of one unit | oracle moves | median / oracle |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        mm = f"{r['moves_mean']:.1f}" if r["moves_mean"] is not None else "-"
        plus = f"{r['moves_mean'] + r['identification_moves']:.1f}" if r["moves_mean"] is not None and r["identification_moves"] else "-"
        ratio = f"{r['over_oracle_median']:.2f}" if r["over_oracle_median"] is not None else "-"
        print(f"| {r['preset']} | {r['model']} | {r['tuned']}/{r['units']} | {mm} | {plus} | {r['oracle_mean']:.1f} | {ratio} |")
    return rows


def run_population(args) -> list[dict]:
    """The twin of ``--units`` identified units: its spreads against the served units' draws."""
    import torch

    from tunekit.filters.coupling_matrix import CouplingMatrixFilter
    from tunekit.procedures.identification import IdentificationError, IdentifySettings, identify_bench, population_twin

    rows = []
    print("| preset | units | spread | served units' draws | twin | from | seconds |")
    print("|---|---|---|---|---|---|---|")
    for preset in args.presets:
        if args.served_set:  # the served physics as given (no fixture): e.g. delay_spread_ns=0.1
            options, fixture = dict(args.served_set), None
        else:
            options, fixture = {**MISMATCHES[preset]["screw law"][0], "q_spread": 0.1}, (10.0, 0.05)
        served = CouplingMatrixFilter(**RECIPES[preset], dtype="float64", **options)
        recipe = CouplingMatrixFilter(**RECIPES[preset], dtype="float64")
        seeds = [900100 + i for i in range(args.units)]
        started, results = time.perf_counter(), []
        for unit in list(seeds):
            with loopback_bench(served, unit, near_tune(served, unit, 1), fixture) as (bench, _):
                try:
                    results.append(identify_bench(bench, recipe, {"kind": "coupling-matrix", **RECIPES[preset]},
                                                  IdentifySettings(**identification_settings(args))))
                except IdentificationError as exc:  # a unit the coupling-matrix law does not explain: said, left out
                    print(f"unit {unit}: refused ({type(exc).__name__}): {str(exc)[:200]}", flush=True)
                    seeds = [s for s in seeds if s != unit]
        table, report = population_twin(recipe, {"kind": "coupling-matrix", **RECIPES[preset]}, results,
                                        IdentifySettings(**identification_settings(args)))
        seconds = time.perf_counter() - started
        units = served.units(torch.tensor(seeds))

        def pooled(logs: np.ndarray) -> float:  # (units, groups): the statistic population_twin computes
            return float(np.sqrt(((logs - logs.mean(axis=0)) ** 2).sum() / (logs.size - logs.shape[1])))

        truths = {"sensitivity_spread": pooled(np.log(units["sensitivity"].numpy()))}
        if "q_scale" in units.keys():
            truths["q_spread"] = pooled(np.log(units["q_scale"].numpy()))
        if "delay_ns" in units.keys():
            truths["delay_spread_ns"] = pooled(units["delay_ns"].numpy())
        if args.twin_out:  # the population twin as a recipe's [filter] table, to train on
            import tomli_w

            out = Path(args.twin_out.replace("{preset}", preset))
            out.write_text(f"# python benchmarks/bench_identify.py population --presets {preset} --units {args.units}"
                           + "".join(f" --served-set {k}={v}" for k, v in options.items()) + "\n"
                           + tomli_w.dumps({"filter": table}))
            print(f"twin of {len(results)} units written to {out}", flush=True)
        for name, value in report["spreads"].items():
            truth = truths.get(name)
            row = {"preset": preset, "units": len(results), "spread": name, "truth": truth, "twin": value,
                   "source": report["spread_sources"][name], "seconds": round(seconds, 1)}
            rows.append(row)
            shown = "-" if truth is None else f"{truth:.4f}"
            print(f"| {preset} | {len(results)} | {name} | {shown} | {value if value is None else f'{value:.4f}'} | "
                  f"{row['source']} | {seconds:.0f} |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("part", choices=["identify", "tune", "population"])
    parser.add_argument("--presets", default="paper-4,chebyshev-6")
    parser.add_argument("--mismatches", default="", help="comma-separated names of MISMATCHES (default all)")
    parser.add_argument("--seeds", default="1,2,3")
    parser.add_argument("--units", type=int, default=10)
    parser.add_argument("--max-steps", type=int, default=40)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--sigma", type=float, default=0.6, help="starts at z* + N(0, sigma) screw units")
    parser.add_argument("--physics", default="coupling-matrix", choices=["coupling-matrix", "combline"],
                        help="identify: the served physics (combline: the second physics, no Jacobian truth)")
    add_identification_options(parser)
    parser.add_argument("--served-set", action="append", default=[], metavar="KEY=VALUE",
                        help="population: the served units' coupling-matrix options instead of the default mismatch "
                             "(TOML values, e.g. delay_spread_ns=0.1); repeatable")
    parser.add_argument("--twin-out", help="population: write the twin's [filter] table here ({preset} is replaced)")
    parser.add_argument("--json")
    args = parser.parse_args()
    import tomllib

    args.served_set = [(k.strip(), tomllib.loads(f"v = {v}")["v"]) for k, _, v in (o.partition("=") for o in args.served_set)]
    import torch

    torch.set_num_threads(args.threads)
    global SIGMA
    SIGMA = args.sigma
    args.presets = [p for p in args.presets.split(",") if p]
    args.mismatches = [m for m in args.mismatches.split(",") if m]
    args.seeds = [int(s) for s in args.seeds.split(",") if s]
    started, load_start = time.perf_counter(), os.getloadavg()[0]
    rows = {"identify": run_identify, "tune": run_tune, "population": run_population}[args.part](args)
    if args.json:
        import sys

        # the form benchmarks/doc_tables.py renders: the command (without --json PATH), the rows
        data = {"command": "python benchmarks/bench_identify.py " + " ".join(a for a in sys.argv[1:] if a != args.json
                                                                         and a != "--json"), "rows": rows}
        if args.part != "population":
            loads = [load_start, *(r["load_average"] for r in rows if "load_average" in r), os.getloadavg()[0]]
            data.update(sigma=args.sigma, threads=args.threads, cpus=os.cpu_count(), wall_s=time.perf_counter() - started,
                        load_average={"min": min(loads), "max": max(loads), "mean": sum(loads) / len(loads)})
        Path(args.json).write_text(json.dumps(data, indent=1, default=str) + "\n")


if __name__ == "__main__":
    main()
