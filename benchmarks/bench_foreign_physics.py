"""Tuners evaluated on the second physics (``combline``) against an oracle that knows its z*.

    python benchmarks/bench_foreign_physics.py                                   # paper-4 and chebyshev-6, 10 units
    python benchmarks/bench_foreign_physics.py --designs paper-4 --units 20 --agents coordinate-search
    python benchmarks/bench_foreign_physics.py --designs paper-4 --run runs/quickstart-...   # a trained policy too
    python benchmarks/bench_foreign_physics.py --designs paper-4 --agents --run RUN --set port_delay_ps=30
    python benchmarks/bench_foreign_physics.py --designs paper-4 chebyshev-6 cavity-12 --run RUN \
        --json benchmarks/results/foreign-physics.json          # the results file docs/physics.md renders

Every design is a ``combline`` filter (``tunekit/filters/combline.py``, ``docs/physics.md``): the
passband, spec and screws of the coupling-matrix preset of that name, a different physics. Held-out
units (seeds ``UNIT_SEED0`` + k, which training never draws), each started at its own solved z* plus
``--start-sigma`` x N(0, 1) screw units (clipped to the travel), the same starts for every agent:

- ``oracle``: walks every screw straight to the combline z* by at most one step and stops at the first
  passing state (``TuningEnv.oracle_steps``);
- ``coordinate-search``: the classical model-free tuner of ``recipes/agents/coordinate-search.toml``;
- ``model-tuner``: ``recipes/agents/model-tuner.toml``, whose model is the *coupling-matrix* preset (its
  design, screw Jacobian and frequency plan): what a factory has, a model of its design, not the unit;
- ``--run DIR``: a trained run's policy (its observation as fitted in training), on the same starts.

Prints, per design and agent: units tuned, mean moves over the tuned ones, mean moves with failures
counted at ``--max-steps``, mean moves / oracle over the tuned ones, median final worst in-band return
loss, CPU seconds. A ``--run`` is evaluated on the designs with its number of screws. ``--json PATH``
writes every printed row, the command (run folders as ``RUN_1``, ...), the load average and the wall
time.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from tunekit.env import TuningEnv
from tunekit.env.build import env_info_of
from tunekit.filters.combline import ComblineFilter
from tunekit.plugins import registry

UNIT_SEED0 = 900_000
AGENTS = {
    "coordinate-search": {"initial_move": 1.0, "expand": 1.5, "shrink": 0.5, "min_move": 0.05,
                          "objective": "soft-worst", "temperature_db": 1.0},
    # no random restarts: on this physics no fit is reliable by the trace noise, so they would run at every
    # step; the rational refit stands in for them (the same moves on the units tried, about 2x faster)
    "model-tuner": {"gain": 1.0, "broyden": True, "noise_db": 0.05, "noise_deg": 0.5, "restarts": 0},
}
# the coupling-matrix model a model tuner works from, per design (the trained presets' options)
MATRIX_MODEL = {"paper-4": {"preset": "paper-4"}, "chebyshev-6": {"preset": "chebyshev-6"},
                "cavity-12": {"preset": "cavity-12", "coupling_screws": True}}


class FixedStartEnv(TuningEnv):
    """A ``TuningEnv`` whose episodes start at given screw positions (one row per env), not random ones."""

    def __init__(self, *args, starts: torch.Tensor, **kwargs):
        self._starts = starts
        super().__init__(*args, **kwargs)

    def _draw_starts(self, env_ids: torch.Tensor, episodes: torch.Tensor) -> torch.Tensor:
        return self._starts[env_ids - self.first_env_id].to(self.screw_low)


def run_episodes(model, observation, agent, starts, seeds, max_steps, setup_model=None, trained=False):
    """Step ``agent`` from ``starts`` on the units ``seeds``; ``(success, steps, final RL dB, oracle steps)``.

    A classical agent is set up on this env (the model tuner with ``setup_model``, its coupling-matrix
    belief); a ``trained`` one keeps the networks it was trained with.
    """
    goal = registry("reward").get("goal").build({})
    env = FixedStartEnv(model, observation, {"goal": (1.0, goal)}, {"num_envs": len(seeds), "max_steps": max_steps},
                        seed=1, auto_reset=False, unit_seeds=seeds, starts=starts)
    oracle = env.oracle_steps()
    if agent is None:
        return None, None, None, oracle
    if not trained:
        info = env_info_of(env)
        if setup_model is not None:
            info.filter_model = setup_model
        agent.setup(info, 1)
    if hasattr(agent, "reset"):
        agent.reset(torch.arange(len(seeds)))
    obs = env.get_observations()
    for t in range(max_steps):
        with torch.no_grad():
            obs, _, _, _ = env.step(agent.act(obs))
        if t % 4 == 3 and bool(env.finished.all()):
            break
    stats = env.episode_stats()
    return stats["success"].cpu(), stats["steps"].cpu(), stats["worst_return_loss_db"].cpu(), oracle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--designs", nargs="+", default=["paper-4", "chebyshev-6"], choices=list(MATRIX_MODEL))
    parser.add_argument("--units", type=int, default=10)
    parser.add_argument("--agents", nargs="*", default=list(AGENTS), choices=list(AGENTS))
    parser.add_argument("--run", action="append", default=[], help="a trained run folder (its design must match)")
    parser.add_argument("--starts", nargs="+", default=["zstar", "uniform"], choices=["zstar", "uniform"],
                        help="zstar: each unit's z* + start-sigma x N(0, 1); uniform: over each screw's travel (the paper's)")
    parser.add_argument("--start-sigma", type=float, default=0.6)
    parser.add_argument("--first-unit", type=int, default=UNIT_SEED0,
                        help="the held-out units are seeds FIRST-UNIT + k (another draw: 900010, 900020, ...)")
    parser.add_argument("--start-seed", type=int, default=7, help="numpy seed of the starts")
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--identify", action="store_true",
                        help="also the model tuner with a twin as its model: identified once per design on unit "
                             "IDENTIFY_UNIT of the combline physics over the loopback bench (benchmarks/bench_identify.py)")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_identify import add_identification_options

    add_identification_options(parser)
    parser.add_argument("--set", dest="options", action="append", default=[], metavar="KEY=VALUE",
                        help="a combline parameter, TOML value (port_delay_ps=30); repeatable")
    parser.add_argument("--json", metavar="PATH", help="also write the rows to this results file")
    args = parser.parse_args()
    started = time.perf_counter()
    import tomllib

    options = {key.strip(): tomllib.loads(f"v = {value}")["v"] for key, _, value in (o.partition("=") for o in args.options)}
    torch.set_num_threads(args.threads)

    print(f"{'design, starts':<24} {'agent':<40} {'tuned':>7} {'moves':>6} {'moves_all':>9} {'/oracle':>7} {'final RL':>8} {'s':>6}")
    for design in args.designs:
        model = ComblineFilter(preset=design, **options)
        seeds = torch.arange(args.first_unit, args.first_unit + args.units)
        units = model.units(seeds)
        found = units["tuned_found"]
        twin = identify_twin(args, design, options) if args.identify else None
        tuned = units["tuned_screws"].double()
        low, high = model.screw_low.double(), model.screw_high.double()
        for start_kind in args.starts:
            rng = np.random.default_rng(args.start_seed)
            if start_kind == "zstar":
                noise = torch.as_tensor(rng.standard_normal(tuple(tuned.shape)))
                starts = torch.minimum(torch.maximum(tuned + args.start_sigma * noise, low), high).to(model.dtype)
                where = f"{design} z*+N(0,{args.start_sigma:g})"
            else:
                starts = (low + (high - low) * torch.as_tensor(rng.random(tuple(tuned.shape)))).to(model.dtype)
                where = f"{design} uniform"
            evaluate_starts(args, model, design, where, units, seeds, found, starts, twin)
    if args.json:
        write_results(args, started)


ROWS: list[dict] = []  # what --json writes: every printed row
LOADS: list[float] = []


def write_results(args, started: float) -> None:
    runs = {path: f"RUN_{k + 1}" for k, path in enumerate(args.run)}
    words = [runs.get(word, word) for word in sys.argv[1:]]
    data = {"command": " ".join(["python benchmarks/bench_foreign_physics.py", *words]),
            "units": args.units, "unit_seed0": args.first_unit, "start_seed": args.start_seed,
            "start_sigma": args.start_sigma,
            "max_steps": args.max_steps, "options": args.options, "threads": args.threads, "cpus": os.cpu_count(),
            "load_average": {"min": min(LOADS), "max": max(LOADS)}, "wall_s": round(time.perf_counter() - started, 1),
            "rows": ROWS}
    Path(args.json).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {args.json}")


IDENTIFY_UNIT = 1001  # not one of the held-out units UNIT_SEED0 + k


def identify_twin(args, design: str, options: dict):
    """``(twin filter or None, identification row)``: one combline unit identified over the loopback bench."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_identify import identification_settings, identify_once, recipe_options

    from tunekit.procedures.identification import _build_filter

    settings = identification_settings(args)
    row = identify_once(design, options, None, settings, IDENTIFY_UNIT, 1, physics="combline",
                        recipe_options=recipe_options(args))
    shown = {k: v for k, v in row.items() if k not in ("twin", "error_text")}
    print(f"identification of combline {design} unit {IDENTIFY_UNIT}: {json.dumps(shown)}", flush=True)
    if "error_text" in row:
        print(f"  refused: {row['error_text']}", flush=True)
    if row.get("twin") is None or "error_text" in row:
        return None, row
    return _build_filter({**row["twin"], "dtype": "float64"}), row


def evaluate_starts(args, model, design, where, units, seeds, found, starts, twin=None) -> None:
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter
    from tunekit.runs import load_trained

    start_rl = model.spec.worst_return_loss_db(model.measure(starts, units))
    print(f"{where:<24} {'(units with z* found; start RL median)':<40} {int(found.sum()):>4}/{args.units:<2} "
          f"{'':>6} {'':>9} {'':>7} {float(start_rl.median()):>8.1f}")
    observation = registry("observation").get("s11-db").build({})
    _, _, _, oracle = run_episodes(model, observation, None, starts, seeds, args.max_steps)
    oracle = oracle.double()
    print(f"{where:<24} {'oracle (combline z*)':<40} {'':>7} {float(oracle.mean()):>6.1f}")
    LOADS.append(os.getloadavg()[0])
    ROWS.append({"design": design, "starts": where.removeprefix(design + " "), "agent": "oracle (combline z*)",
                 "units": args.units, "found": int(found.sum()), "start_rl_median_db": float(start_rl.median()),
                 "moves": float(oracle.mean())})
    rows = [(name, None) for name in args.agents] + [(path, "run") for path in args.run
                                                     if _screws_of_run(path) == model.num_screws]
    if twin is not None and twin[0] is not None:
        rows.append(("model-tuner", "twin"))
    for name, kind in rows:
        t0 = time.process_time()
        setup_model = None
        if kind == "twin":
            agent = registry("agent").get(name).build(AGENTS[name])
            observation = registry("observation").get("s11-db").build({})
            state = None
            setup_model = twin[0]
            label = f"model-tuner (twin, +{twin[1].get('moves')} ident. moves)"
        elif kind == "run":
            trained = load_trained(name)
            built = trained.built
            agent, observation = built.agent, built.env.observation
            state = observation.state_dict() if hasattr(observation, "state_dict") else None
            label = f"{trained.recipe.name} seed {trained.recipe.seed} (trained on the coupling-matrix preset)"
        else:
            agent = registry("agent").get(name).build(AGENTS[name])
            observation = registry("observation").get("s11-db").build({})
            state = None
            label = name
            if name == "model-tuner":
                setup_model = CouplingMatrixFilter(**MATRIX_MODEL[design])
        if state is not None:  # keep the trained fit: the env's setup would refit it on this physics
            _restore = observation.setup
            observation.setup = lambda *a, **k: observation.load_state_dict(state)  # noqa: E731
        try:
            success, steps, final, _ = run_episodes(model, observation, agent, starts, seeds, args.max_steps,
                                                    setup_model, trained=kind == "run")
        except Exception as exc:  # a tuner that cannot run on this physics is a row, not a crash
            print(f"{where:<24} {label:<40} failed: {type(exc).__name__}: {exc}")
            ROWS.append({"design": design, "starts": where.removeprefix(design + " "), "agent": label,
                         "failed": f"{type(exc).__name__}: {exc}"})
            continue
        finally:
            if state is not None:
                observation.setup = _restore
        seconds = time.process_time() - t0
        ok = success.bool()
        moves = float(steps[ok].double().mean()) if ok.any() else math.nan
        moves_all = float(torch.where(ok, steps, torch.full_like(steps, args.max_steps)).double().mean())
        ratio = float((steps[ok].double() / oracle[ok].clamp_min(1)).mean()) if ok.any() else math.nan
        print(f"{where:<24} {label:<40} {int(ok.sum()):>4}/{args.units:<2} {moves:>6.1f} {moves_all:>9.1f} "
              f"{ratio:>7.2f} {float(final.median()):>8.1f} {seconds:>6.0f}")
        LOADS.append(os.getloadavg()[0])
        ROWS.append({"design": design, "starts": where.removeprefix(design + " "), "agent": label,
                     "tuned": int(ok.sum()), "units": args.units, "moves": None if math.isnan(moves) else moves,
                     "moves_all": moves_all, "per_oracle": None if math.isnan(ratio) else ratio,
                     "final_rl_median_db": float(final.median()), "cpu_s": round(seconds, 1),
                     "identification_moves": twin[1].get("moves") if kind == "twin" else None})


@functools.lru_cache(maxsize=None)
def _screws_of_run(path: str) -> int:
    """The screws of a trained run's env (loaded once per run, not per design and start)."""
    from tunekit.runs import load_trained

    return int(load_trained(path).built.env.num_actions)


if __name__ == "__main__":
    main()
