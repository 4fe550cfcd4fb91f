"""Training: build what a recipe composes, train its agent, test it as it learns, evaluate it.

``train(recipe, folder, ...)`` is what ``tunekit run`` calls for a recipe with an ``[agent]``:

1. build the filter model (on the device), the observation (a PCA basis is fitted here and stored as
   ``observation.pt`` in the run folder), the weighted reward terms and the ``TuningEnv``;
2. set up the agent for the env (``Agent.setup(EnvInfo, seed)``); an agent that cannot drive the
   env's action space raises a ``TunekitError`` there, before anything is trained;
3. train within the ``[train]`` budget (episodes and/or env steps, whichever ends first):

   - agents with ``learns = False`` (classical tuners) skip training;
   - agents with a ``train_with(env, loop)`` method drive their own loop (PPO through rsl-rl):
     ``env`` is the training env wrapped so that every step they take is counted and logged,
     and a step past the budget raises ``StopTraining``, which ends training here;
   - every other agent is stepped here: ``act(obs, explore=True)``, ``env.step``, then
     ``observe(obs, actions, rewards, next_obs, terminated, dones)`` with the *terminal*
     observation of envs that auto-reset and ``terminated`` true only where the spec was met
     (a time-out bootstraps);

4. test after every ``train.eval_every_episodes`` training episodes: ``train.eval_episodes``
   greedy episodes through the shared evaluation protocol, test ``k`` starting from seed
   ``eval.seed + 1 + k`` (so every agent and run faces the same starts);
5. evaluate the trained agent with the ``[eval]`` protocol, draw the plots, return the summary.

After each test the result is published to in-process listeners
(``tunekit.events.publish_test``; optuna prunes there) and training stops early when
``train.stop_at_success_rate`` is reached.

What a run folder receives: ``metrics.jsonl`` rows (``type`` = ``episode``: steps, return,
success, per-term reward sums, mean losses since the last row, ``q_fixed`` the mean Q of a fixed set
of 64 start states (the paper's Fig. 10b); ``test``: success rate, mean/median steps, per-episode
steps; ``agent``: an own-loop agent's scalars; ``eval``: the final evaluation), the same scalars as TensorBoard event files in the folder itself (step = env steps),
``checkpoints/last.pt`` every ``train.checkpoint_every_episodes`` episodes and
``checkpoints/final.pt`` at the end, ``plots/*.png``. A checkpoint holds everything needed to
continue bit for bit: agent (networks, optimisers, replay and its position, RNG), env state, the
observation basis, counters, torch RNG states and the number of metric rows written; ``resume``
cuts ``metrics.jsonl`` back to that number.

The loop API an own-loop agent sees (``TrainingLoop``): ``loop.done`` (budget spent or early
stop), ``loop.remaining_env_steps`` / ``loop.remaining_episodes`` (None when that budget is not
set), ``loop.env_steps``, ``loop.episodes``, ``loop.folder`` (the ``RunFolder``, for its own
logs), ``loop.log({name: value})`` for its own scalars. Its checkpoints are taken between env
steps, so a resumed own-loop agent continues from its saved weights (bit for bit only if its
``state_dict`` holds everything it needs). ``summary.json`` is described in ``tunekit.experiment.summary``.

The modules: ``tunekit.runs`` builds the components, saves and checks checkpoints and holds the
step loop; ``tunekit.experiment.loop`` the ``TrainingLoop`` (counting, rows, tests, checkpoints);
``tunekit.experiment.summary`` the final evaluation and ``summary.json``. This module trains and
re-evaluates; import the others' names from their own modules.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from tunekit.env.evaluation import evaluate
from tunekit.experiment.loop import TrainingLoop
from tunekit.experiment.summary import finish
from tunekit.recipe import Recipe
from tunekit.runfolder import RunFolder, write_json_atomic
from tunekit.runs.build import Built, build
from tunekit.runs.checkpoint import (check_fingerprint, check_resumable, load_checkpoint, load_env_state, loaded,
                                     store_observation, stored_observation)
from tunekit.runs.loading import load_trained
from tunekit.settings import EvalSettings, held_out_problem
from tunekit.transfer.recorder import recorder_for


def train(recipe: Recipe, folder: RunFolder, device: str = "cpu", console=None, resume: bool = False,
          progress: bool = True, built: Built | None = None) -> dict[str, Any]:
    """Train and evaluate ``recipe``'s agent into ``folder``; returns the summary (see module doc).

    Three steps, each once: build (or restore from the last checkpoint with ``resume``), the
    ``TrainingLoop`` steps, ``finish`` evaluates and reports. ``built`` is what ``preflight`` built
    for a new run (seeded as training seeds); without it the recipe is built here.
    """
    from torch.utils.tensorboard import SummaryWriter

    with torch_threads(recipe.train.torch_threads):
        built, checkpoint, state = _build_or_restore(recipe, folder, device, resume, built)
        writer = SummaryWriter(log_dir=str(folder.path), purge_step=(state["loop"]["env_steps"] + 1) if state else None,
                               flush_secs=10)
        try:
            loop = TrainingLoop(built, folder, writer, console)
            if state is not None:
                loop.resume_from(checkpoint, state)
            loop.pairs = recorder_for(built, folder, loop)
            loop.run(_progress_console(console, progress))
            return finish(built, folder, loop, writer)
        finally:
            writer.close()


@contextmanager
def torch_threads(threads: int | None):
    """torch's intra-op threads set to ``threads`` (None: left as they are) for the block."""
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _build_or_restore(recipe: Recipe, folder: RunFolder, device: str, resume: bool, built: Built | None):
    """``(built, checkpoint path, checkpoint state)``: the run's components, restored from its last
    checkpoint with ``resume`` (path and state None for a new run, whose observation is stored)."""
    path = state = None
    if resume:
        path = check_resumable(recipe, folder)
        state = load_checkpoint(path)
    elif built is None:
        torch.manual_seed(recipe.seed)
    if built is None or state is not None:
        observation_state = state["observation"] if state else stored_observation(folder)
        built = build(recipe, device, observation_state=observation_state)
    if state is not None:
        check_fingerprint(path, state["fingerprint"], built)
        loaded(path, "agent state", lambda: built.agent.load_state_dict(state["agent"]))
        loaded(path, "env state", lambda: load_env_state(built.env, state["env"]))
    else:
        store_observation(folder, built.observation)
    return built, path, state


def _progress_console(console, show: bool):
    if not show:
        from rich.console import Console

        return Console(stderr=True, quiet=True)
    return console


def evaluate_run(run_dir: str | Path, episodes: int | None = None, individual_seed: int | None = None,
                 device: str = "cpu") -> dict[str, Any]:
    """Evaluate a run's trained policy again with its ``[eval]`` protocol; writes ``eval-<time>.json``.

    Args:
        run_dir: the run folder.
        episodes: test episodes instead of ``eval.episodes``.
        individual_seed: test on this unit (individual) instead of ``eval.unit_seeds``; reported as
            ``units = "held-out"`` unless the run trained on it (or, over units, on its seed range).
        device: torch device.
    """
    from datetime import datetime

    trained = load_trained(run_dir, device)
    built, checkpoint = trained.built, trained.checkpoint
    changes: dict[str, Any] = {}
    if episodes is not None:
        changes["episodes"] = episodes
    if individual_seed is not None:
        # the label says what the unit is to this run: a training unit is tested, and reported, as such
        held_out = held_out_problem(built.recipe.env, EvalSettings(units="held-out", unit_seeds=[individual_seed])) is None
        changes.update(unit_seeds=[individual_seed], units="held-out" if held_out else "training")
    settings = built.recipe.eval.model_copy(update=changes)
    torch.manual_seed(built.recipe.seed)
    result = evaluate(built.env, built.agent, settings)
    out = {
        "run": str(Path(run_dir)),
        "checkpoint": checkpoint.name if checkpoint else None,
        "settings": settings.model_dump(mode="json"),
        "eval": result.summary(),
        "per_episode": result.per_episode.as_dict(),
    }
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    path = trained.folder.inside(f"eval-{stamp}.json", "evaluation file")
    suffix = 2
    while path.exists() or path.is_symlink():
        path = trained.folder.inside(f"eval-{stamp}-{suffix}.json", "evaluation file")
        suffix += 1
    write_json_atomic(path, out)
    out["path"] = str(path)
    return out

