"""Is a surrogate faithful enough to train on? The paper's procedure, against the simulator as the truth.

For each N: fit a surrogate on N random pairs of the ``paper-4`` unit (the robot's procedure),
train an agent on the surrogate only, then evaluate the trained policy with the shared protocol on
the surrogate and on the true coupling-matrix filter (same unit, same seeded starts)::

    python benchmarks/surrogate_fidelity.py --pairs 300,1000,2400 --out runs/surrogate-fidelity

Writes ``pairs.h5``, ``surrogate-N.pt`` (+ ``.png``), ``train-N/`` run folders, ``results.json``
and ``table.md`` under ``--out``; rerunning reuses what is there (sampling resumes, finished
fits and runs are kept).
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", default="300,1000,2400", help="comma-separated data set sizes N")
    parser.add_argument("--out", default="runs/surrogate-fidelity")
    parser.add_argument("--agent-recipe", default="recipes/agents/ppo.toml", help="recipe whose [agent] trains")
    parser.add_argument("--env-steps", type=int, default=1_500_000, help="training budget per surrogate")
    parser.add_argument("--fit-time-limit", type=float, default=300.0, help="seconds per surrogate fit")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--baseline", action="store_true", help="also train on the true filter")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from tunekit.data.dataset import read_dataset
    from tunekit.data.fitting import FitSettings, fit_surrogate
    from tunekit.data.sampling import sample_dataset
    from tunekit.recipe import recipe_from_dict

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = [int(n) for n in args.pairs.split(",")]
    truth = {"kind": "coupling-matrix", "preset": "paper-4"}
    sample_dataset(recipe_from_dict({"seed": 1, "filter": truth}), max(sizes), out / "pairs.h5")
    pairs = read_dataset(out / "pairs.h5")
    results_path = out / "results.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}

    for n in sizes:
        key = str(n)
        row = results.setdefault(key, {"pairs": n})
        model_path = out / f"surrogate-{n}.pt"
        if "fit" not in row or not model_path.exists():
            fit = fit_surrogate(pairs.subset(slice(0, n)), FitSettings(time_limit_s=args.fit_time_limit))
            fit.save(model_path)
            fit.plot(model_path.with_suffix(".png"))
            row["fit"] = fit.report
            results_path.write_text(json.dumps(results, indent=2))
        if "true" not in row:
            row.update(train_and_evaluate(args, {"kind": "surrogate", "path": str(model_path)}, truth, out / f"train-{n}"))
            results_path.write_text(json.dumps(results, indent=2))
        print(json.dumps(row, indent=2), flush=True)
    if args.baseline and "true-filter" not in results:
        results["true-filter"] = {"pairs": None, **train_and_evaluate(args, truth, truth, out / "train-true")}
        results_path.write_text(json.dumps(results, indent=2))
    (out / "table.md").write_text(table(results, args))
    print(table(results, args))


def train_and_evaluate(args, filter_table: dict, truth: dict, folder: Path) -> dict:
    """Train the agent recipe on ``filter_table``; evaluate the policy there and on ``truth``."""
    from tunekit.env.build import build_env
    from tunekit.experiment import runner
    from tunekit.env.evaluation import evaluate
    from tunekit.experiment.summary import eval_summary
    from tunekit.runs import load_trained
    from tunekit.recipe import recipe_from_dict

    data = tomllib.loads(Path(args.agent_recipe).read_text(encoding="utf-8"))
    data.update(name=folder.name, filter=dict(filter_table))
    data.setdefault("train", {}).update(env_steps=args.env_steps, torch_threads=args.threads)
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
    keep = ("success_rate", "mean_steps", "median_steps", "p90_steps", "final_return_loss_db_mean")
    return {"train": {k: summary["train"].get(k) for k in ("env_steps", "episodes", "seconds", "stopped_early")},
            "seconds": round(seconds, 1), "trained_on": {k: trained_on.get(k) for k in keep},
            "true": {k: on_truth.get(k) for k in keep}}


def table(results: dict, args) -> str:
    lines = [f"agent: {args.agent_recipe} (at most {args.env_steps:,} env steps), 100 seeded test episodes each", "",
             "| pairs N | S11 error dB mean / p95 / worst | worst-RL error dB p95 | trained env steps | success on surrogate "
             "| success on true filter | median steps (true) |",
             "|---|---|---|---|---|---|---|"]
    for key, row in sorted(results.items(), key=lambda item: (item[1]["pairs"] is None, item[1]["pairs"] or 0)):
        fit = row.get("fit")
        error = (f"{fit['s11_db_error_mean']:.3f} / {fit['s11_db_error_p95']:.3f} / {fit['s11_db_error_worst']:.2f}"
                 if fit else "(trained on the true filter)")
        rl = f"{fit['worst_return_loss_error_db_p95']:.3f}" if fit else "-"
        if "true" not in row:
            lines.append(f"| {row['pairs']} | {error} | {rl} | - | - | - | - |")
            continue
        lines.append(f"| {row['pairs'] or 'true filter'} | {error} | {rl} | {row['train']['env_steps']:,} | "
                     f"{100 * row['trained_on']['success_rate']:.0f}% | {100 * row['true']['success_rate']:.0f}% | "
                     f"{row['true']['median_steps']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
