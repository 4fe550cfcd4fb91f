"""The end of a training run: the final evaluation, ``summary.json`` and its ``eval`` and ``train`` blocks.

``summary.json``: ``eval.*`` (``EvalResult.summary``: ``success_rate``, ``mean_steps`` and
``median_steps`` over the tuned episodes, ``mean_steps_all`` over every episode with a failure
counted at the step limit, ``oracle_steps_mean`` the z*-aware straight-line tuner that stops at the
first passing state, ``steps_to_zstar`` the full steps to z* exactly (the old oracle),
``oracle_ratio`` = the tuned episodes' mean steps over the oracle's on the same episodes,
``oracle_ratio_all`` = ``mean_steps_all`` over the oracle's mean, ...) and ``train.*``
(``env_steps``, ``episodes``, ``seconds``, ``episodes_to_converge``: the training episodes before the
first test from which every later test succeeded in full, null unless at least
``CONVERGE_MIN_TESTS`` such tests end the run; ``episodes_to_95`` / ``env_steps_to_95`` /
``seconds_to_95``: the training episodes, env steps and seconds completed before the first periodic
test, ``train.eval_episodes`` greedy episodes, in which at least 95 % of the episodes were tuned;
null when no test got there).
"""

from __future__ import annotations

import math
from typing import Any

from tunekit.contracts import EvalResult
from tunekit.env.evaluation import evaluate
from tunekit.experiment.loop import TrainingLoop
from tunekit.runfolder import RunFolder
from tunekit.runs.build import Built
from tunekit.runs.checkpoint import describe_table

CONVERGE_MIN_TESTS = 5  # successful tests that must end a run for it to count as converged


def finish(built: Built, folder: RunFolder, loop: TrainingLoop, writer) -> dict[str, Any]:
    """Evaluate the trained agent with ``[eval]``, log the ``eval`` row, draw the plots; returns the summary."""
    result = evaluate(built.env, built.agent, built.recipe.eval)
    summary = {
        "agent": built.recipe.component("agent").component.name,
        "filter": describe_table(built.recipe.component("filter").resolved()),
        "eval": result.summary(),
        "train": train_summary(loop, built.agent.learns),
    }
    for key, value in summary["eval"].items():
        if isinstance(value, int | float) and value is not None and math.isfinite(value):
            writer.add_scalar(f"eval/{key}", value, loop.env_steps)
    folder.log({"type": "eval", "env_steps": loop.env_steps, "episode": loop.episodes,
                **result.scalars(), "per_episode_steps": result.per_episode.steps})
    try:
        from tunekit.experiment.plots import plot_run  # matplotlib: only once a run has finished

        summary["plots"] = [p.name for p in plot_run(folder, built)]
    except Exception as exc:  # a plot must never cost a finished run its summary
        summary["plots_error"] = f"{type(exc).__name__}: {exc}"
    return summary


def eval_summary(result: EvalResult) -> dict[str, Any]:
    """The ``eval`` block of summary.json from an ``evaluate`` result (``result.summary()``)."""
    return result.summary()


def train_summary(loop: TrainingLoop, learns: bool = True) -> dict[str, Any]:
    """The ``train`` block of summary.json: budget used, time, and how soon tests succeeded."""
    tests = loop.tests
    # The first test from which every later test succeeded in full; a streak shorter than
    # CONVERGE_MIN_TESTS at the very end of training is luck, not convergence, and counts as never.
    streak = 0
    for t in reversed(tests):
        if t["success_rate"] < 1.0:
            break
        streak += 1
    converge = tests[len(tests) - streak] if streak >= min(CONVERGE_MIN_TESTS, len(tests)) and streak else None
    first_95 = next((t for t in tests if t["success_rate"] >= 0.95), None)
    return {
        "learns": learns,
        "env_steps": loop.env_steps,
        "episodes": loop.episodes,
        "seconds": round(loop.seconds, 3),
        "updates": int(getattr(getattr(loop.built, "agent", None), "updates", 0)),
        "tests": len(tests),
        "last_test_success_rate": tests[-1]["success_rate"] if tests else None,
        "episodes_to_converge": converge["episodes"] if converge else None,
        "final_success_streak_tests": streak,
        "env_steps_to_converge": converge["env_steps"] if converge else None,
        "episodes_to_95": first_95["episodes"] if first_95 else None,
        "env_steps_to_95": first_95["env_steps"] if first_95 else None,
        "seconds_to_95": round(first_95["seconds"], 3) if first_95 else None,
        "stopped_early": loop.stopped_early,
    }

