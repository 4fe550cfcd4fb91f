"""Is a surrogate faithful enough to train on? The paper's procedure, against the simulator as the truth.

For each N: fit a surrogate on N random pairs of the ``paper-4`` unit 0 (the robot's procedure),
train an agent on the surrogate only, then evaluate the trained policy with the shared protocol on
the surrogate and on the true coupling-matrix filter (same unit, same seeded starts)::

    python benchmarks/surrogate_fidelity.py --pairs 30,100,300,1000,2400 --baseline --out runs/surrogate-fidelity

The agent is the ``[agent]``, ``[observation]``, ``[reward]``, ``[env]`` and ``[train]`` of
``--agent-recipe`` (default: the single-unit TD3 transfer source, complex S11 with return-loss
shaping), trained on the one unit the data were measured on (``env.randomize_units = false``) and
tested on it (``eval.units = "training"``): a surrogate models one unit, so both evaluations must
ask about that unit. ``--seeds`` repeats every training (not the fit) once per seed.

Writes ``pairs.h5``, ``surrogate-N.pt`` (+ ``.png``), ``train-N/`` run folders, ``results.json``
and ``table.md`` under ``--out``; rerunning reuses what is there (sampling resumes, finished
fits and runs are kept). ``--json PATH`` also writes every row, each seed's run and, per surrogate,
the margin it predicts at the unit's tuned screws and the best of 20,000 states within +-0.5 screw
units of them, with the command (``--out`` as ``DIR``), the load average and the wall time, for
``benchmarks/doc_tables.py`` (renderer ``surrogate-fidelity``).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import threading
import time
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", default="300,1000,2400", help="comma-separated data set sizes N")
    parser.add_argument("--out", default="runs/surrogate-fidelity")
    parser.add_argument("--agent-recipe", default="recipes/transfer/source-paper-4-td3.toml",
                        help="recipe whose [agent], [observation], [reward], [env] and [train] train")
    parser.add_argument("--env-steps", type=int, default=200_000, help="training budget per surrogate")
    parser.add_argument("--seeds", default="1", help="comma-separated training seeds")
    parser.add_argument("--fit-time-limit", type=float, default=300.0, help="seconds per surrogate fit")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--baseline", action="store_true", help="also train on the true filter")
    parser.add_argument("--json", type=Path, help="also write the rows, every seed's run, the command and the "
                        "conditions here (benchmarks/doc_tables.py renders them)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    loads = [os.getloadavg()[0]]
    done = threading.Event()

    def sample_load() -> None:
        while not done.wait(15.0):
            loads.append(os.getloadavg()[0])

    threading.Thread(target=sample_load, daemon=True).start()

    from tunekit.data.dataset import read_dataset
    from tunekit.data.fitting import FitSettings, fit_surrogate
    from tunekit.data.sampling import sample_dataset
    from tunekit.recipe import recipe_from_dict

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = [int(n) for n in args.pairs.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    truth = {"kind": "coupling-matrix", "preset": "paper-4"}
    sample_dataset(recipe_from_dict({"seed": 1, "filter": truth}), max(sizes), out / "pairs.h5")
    pairs = read_dataset(out / "pairs.h5")
    results_path = out / "results.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}

    def save() -> None:
        tmp = results_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(results, indent=2))
        tmp.replace(results_path)

    def train_seeds(row: dict, filter_table: dict, prefix: str) -> None:
        """Train and evaluate on ``filter_table`` once per seed not yet in ``row["runs"]``."""
        runs = row.setdefault("runs", {})
        for seed in seeds:
            if str(seed) not in runs:
                runs[str(seed)] = train_and_evaluate(args, filter_table, truth, out / f"{prefix}-seed{seed}", seed)
                save()

    for n in sizes:
        row = results.setdefault(str(n), {"pairs": n})
        model_path = out / f"surrogate-{n}.pt"
        if "fit" not in row or not model_path.exists():
            fit = fit_surrogate(pairs.subset(slice(0, n)), FitSettings(time_limit_s=args.fit_time_limit))
            fit.save(model_path)
            fit.plot(model_path.with_suffix(".png"))
            row["fit"] = fit.report
            row.pop("runs", None)  # a new fit: its trainings are new too
            save()
        train_seeds(row, {"kind": "surrogate", "path": str(model_path.resolve())}, f"train-{n}")
        print(json.dumps(row, indent=2), flush=True)
    if args.baseline:
        train_seeds(results.setdefault("true-filter", {"pairs": None}), truth, "train-true")
    (out / "table.md").write_text(table(results, args, seeds))
    print(table(results, args, seeds))
    if args.json:
        done.set()
        loads.append(os.getloadavg()[0])
        write_json(args, results, sizes, seeds, out, truth, {"min": min(loads), "max": max(loads)},
                   time.perf_counter() - started)


def surrogate_margins(model_path: Path, truth: dict, states: int = 20_000, reach: float = 0.5) -> dict:
    """The spec margin the surrogate predicts at the true unit 0's tuned screws, and the best of ``states``
    seeded states uniform within +-``reach`` screw units of them."""
    from tunekit.data.surrogate import SurrogateFilter
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    true_filter = CouplingMatrixFilter(preset=truth["preset"], dtype="float64")
    tuned = true_filter.tuned_screws(true_filter.units(torch.tensor([0])))
    model = SurrogateFilter(str(model_path), dtype="float64")
    units = model.units(torch.tensor([0]))
    at_tuned = float(model.spec.margin_db(model.measure(tuned.to(torch.float64), units))[0])
    g = torch.Generator().manual_seed(0)
    near = tuned.to(torch.float64) + reach * (2 * torch.rand(states, tuned.shape[-1], generator=g, dtype=torch.float64) - 1)
    near = torch.minimum(torch.maximum(near, model.screw_low.to(torch.float64)), model.screw_high.to(torch.float64))
    best = float(model.spec.margin_db(model.measure(near, units)).max())
    return {"margin_at_tuned_db": at_tuned, "best_margin_near_tuned_db": best, "states": states, "reach": reach}


def write_json(args, results: dict, sizes: list[int], seeds: list[int], out: Path, truth: dict, load: dict,
               wall_s: float) -> None:
    """``--json``: the rows in the order run (surrogates by N, then the true filter), each seed's run."""
    from tunekit.recipe import load_recipe

    words = []
    argv = sys.argv[1:]
    skip = False
    for word in argv:
        if skip:
            skip = False
            continue
        if word == "--out":
            words += ["--out", "DIR"]
            skip = True
        elif word.startswith("--out="):
            words.append("--out=DIR")
        else:
            words.append(word)
    recipe = load_recipe(args.agent_recipe)
    rows = []
    for key in [str(n) for n in sizes] + (["true-filter"] if args.baseline else []):
        row = results[key]
        fit = row.get("fit")
        entry = {"pairs": row["pairs"], "fit": fit, "runs": [{"seed": s, **row["runs"][str(s)]} for s in seeds]}
        if fit is not None:
            entry["surrogate"] = surrogate_margins(out / f"surrogate-{row['pairs']}.pt", truth)
        rows.append(entry)
    data = {"command": shlex.join(["python", "benchmarks/surrogate_fidelity.py", *words]),
            "truth": truth, "agent_recipe": args.agent_recipe, "env_steps": args.env_steps, "seeds": seeds,
            "fit_time_limit_s": args.fit_time_limit, "max_pairs": max(sizes),
            "eval_episodes": recipe.eval.episodes, "max_steps": recipe.eval.max_steps,
            "threads": args.threads, "cpus": os.cpu_count(), "load_average": load, "wall_s": round(wall_s, 1),
            "rows": rows}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(data, indent=2) + "\n")


def train_and_evaluate(args, filter_table: dict, truth: dict, folder: Path, seed: int) -> dict:
    """Train the agent recipe on ``filter_table``, unit 0; evaluate the policy there and on ``truth``, unit 0."""
    import copy

    from tunekit.env.build import build_env
    from tunekit.env.evaluation import evaluate
    from tunekit.experiment import runner
    from tunekit.experiment.summary import eval_summary
    from tunekit.recipe import load_recipe, recipe_from_dict
    from tunekit.runs import load_trained

    data = copy.deepcopy(load_recipe(args.agent_recipe).data)
    data.pop("extends", None)
    data.update(name=folder.name, seed=seed, filter=dict(filter_table))
    data.setdefault("env", {}).update(randomize_units=False, unit_seed=0)
    evaluation = data.setdefault("eval", {})
    evaluation["units"] = "training"
    evaluation.pop("unit_seeds", None)
    train = data.setdefault("train", {})
    train.pop("record_pairs", None)
    train.update(env_steps=args.env_steps, torch_threads=args.threads)
    recipe = recipe_from_dict(data)
    started = time.monotonic()
    if not (folder / "summary.json").exists():
        runner.run(recipe, out=folder)
    seconds = time.monotonic() - started
    built = load_trained(folder).built
    trained_on = eval_summary(evaluate(built.env, built.agent, built.recipe.eval))
    true_env = build_env(truth["kind"], {k: v for k, v in truth.items() if k != "kind"},
                         built.recipe.component("observation").component.name,
                         built.recipe.component("observation").params.model_dump(),
                         {name: spec.resolved() for name, spec in built.recipe.rewards.items()},
                         built.recipe.env.model_copy(update={"num_envs": 1}), seed=built.recipe.seed,
                         observation_state=built.observation.state_dict())
    on_truth = eval_summary(evaluate(true_env, built.agent, built.recipe.eval))
    summary = json.loads((folder / "summary.json").read_text())
    keep = ("success_rate", "mean_steps", "mean_steps_all", "median_steps", "p90_steps", "final_return_loss_db_mean")
    return {"train": {k: summary["train"].get(k) for k in ("env_steps", "episodes", "seconds", "stopped_early")},
            "seconds": round(seconds, 1), "trained_on": {k: trained_on.get(k) for k in keep},
            "true": {k: on_truth.get(k) for k in keep}}


def _spread(values: list[float], fmt: str = "{:.0f}") -> str:
    """``mean (min-max)``, or the value alone when every seed gave it."""
    if not values:
        return "-"
    if len(set(values)) == 1:
        return fmt.format(values[0])
    return f"{fmt.format(sum(values) / len(values))} ({fmt.format(min(values))}-{fmt.format(max(values))})"


def table(results: dict, args, seeds: list[int]) -> str:
    lines = [f"agent: {args.agent_recipe} (at most {args.env_steps:,} env steps, seeds {', '.join(map(str, seeds))}), "
             "100 seeded test episodes on unit 0 each; success in %, mean (min-max) over seeds", "",
             "| pairs N | S11 error dB mean / p95 / worst | worst-RL error dB p95 | trained env steps | success on surrogate "
             "| success on true filter | mean steps, failures at the limit (true) |",
             "|---|---|---|---|---|---|---|"]
    for _, row in sorted(results.items(), key=lambda item: (item[1]["pairs"] is None, item[1]["pairs"] or 0)):
        fit = row.get("fit")
        error = (f"{fit['s11_db_error_mean']:.3f} / {fit['s11_db_error_p95']:.3f} / {fit['s11_db_error_worst']:.2f}"
                 if fit else "-")
        rl = f"{fit['worst_return_loss_error_db_p95']:.3f}" if fit else "-"
        runs = [row.get("runs", {})[str(s)] for s in seeds if str(s) in row.get("runs", {})]
        if not runs:
            lines.append(f"| {row['pairs'] or 'true filter'} | {error} | {rl} | - | - | - | - |")
            continue
        steps = _spread([r["train"]["env_steps"] for r in runs], "{:,.0f}")
        on_surrogate = _spread([100 * r["trained_on"]["success_rate"] for r in runs]) if fit else "-"
        on_truth = _spread([100 * r["true"]["success_rate"] for r in runs])
        mean_all = _spread([r["true"]["mean_steps_all"] for r in runs], "{:.1f}")
        lines.append(f"| {row['pairs'] or 'trained on the true filter'} | {error} | {rl} | {steps} | {on_surrogate} | "
                     f"{on_truth} | {mean_all} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
