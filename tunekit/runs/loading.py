"""``load_trained``: the one loader of a trained run, for ``tunekit eval``, ``transfer`` and ``apply``."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tunekit.errors import TunekitError
from tunekit.recipe import Recipe, load_recipe
from tunekit.runfolder import RunFolder
from tunekit.runs.build import Built, build
from tunekit.runs.checkpoint import check_fingerprint, load_checkpoint, load_policy_weights, loaded, stored_observation


@dataclass
class TrainedRun:
    """A finished (or interrupted) run with its trained policy loaded.

    Attributes:
        folder: the run folder.
        recipe: its resolved recipe (``recipe.toml``).
        built: filter, observation (its stored fit), rewards, a single env and the agent with the trained
            weights loaded for acting.
        checkpoint: the checkpoint the weights came from; None for an agent that does not learn.
        state: that checkpoint's content (None without one).
    """

    folder: RunFolder
    recipe: Recipe
    built: Built
    checkpoint: Path | None
    state: dict[str, Any] | None

    @property
    def agent_state(self) -> dict[str, Any] | None:
        return None if self.state is None else self.state["agent"]

    @property
    def step_size(self) -> float:
        """The screw move of the policy's action 1.0 (``[env].step_size``), normalised screw units."""
        return float(self.recipe.env.step_size)

    @property
    def unit_seed(self) -> int:
        """The unit trained on (``[env].unit_seed``; one of many when ``randomize_units``)."""
        return int(self.recipe.env.unit_seed)

    @property
    def fingerprint(self) -> dict[str, Any] | None:
        return None if self.state is None else self.state["fingerprint"]

    def fresh_agent(self, **param_changes: Any):
        """A new agent of the run's kind (``param_changes``: agent parameters to change, unknown ones
        ignored) with the checkpoint loaded in full (optimisers, replay, RNG), to train on."""
        recipe = self.recipe
        if param_changes:
            spec = recipe.component("agent")
            known = {k: v for k, v in param_changes.items() if k in spec.component.params.model_fields}
            spec = type(spec)(spec.path, spec.component, spec.params.model_copy(update=known))
            recipe = copy.copy(recipe)
            recipe.components = {**self.recipe.components, "agent": spec}
        observation_state = self.state["observation"] if self.state else stored_observation(self.folder)
        built = build(recipe, str(self.built.device), observation_state=observation_state, num_envs=1)
        if self.state is not None:
            loaded(self.checkpoint, "agent state", lambda: built.agent.load_state_dict(self.state["agent"]))
        return built.agent


def load_trained(run_dir: str | Path, device: str = "cpu", *, key: str | None = None,
                 require_learned: bool = False) -> TrainedRun:
    """Open the run folder ``run_dir`` and load its trained policy (a single env).

    The checkpoint is ``checkpoints/final.pt``, else the latest periodic one; its fingerprint must fit
    the rebuilt components. A tuner that does not learn needs none (its observation fit comes from
    ``observation.pt``).

    Args:
        run_dir: the folder ``tunekit run`` wrote.
        device: torch device.
        key: how messages name the folder (``transfer.source``); default ``run``.
        require_learned: refuse an agent that does not learn (there is no policy to move).

    Raises:
        TunekitError: not a run folder, no recipe, no agent, no saved policy, or a checkpoint that
            does not fit the recipe.
    """
    path = Path(run_dir)
    where = f"{key} = {str(path)!r}" if key else f"run {str(path)!r}"
    if not path.is_dir():
        raise TunekitError(f"{where}: no such run folder (give the folder `tunekit run` wrote, e.g. runs/<name>-<time>)")
    folder = RunFolder.open(path)
    if not folder.recipe_path.is_file():
        raise TunekitError(f"{where}: the run folder has no recipe.toml, so its policy cannot be rebuilt")
    recipe = load_recipe(folder.recipe_path, saved=True)
    if not recipe.has("agent"):
        raise TunekitError(f"{where}: the run trained no agent (its recipe has no [agent]); there is no policy to load")
    checkpoint = folder.policy_checkpoint()
    state = load_checkpoint(checkpoint) if checkpoint is not None else None
    observation_state = state["observation"] if state else stored_observation(folder)
    built = build(recipe, device, observation_state=observation_state, num_envs=1)
    if require_learned and not built.agent.learns:
        raise TunekitError(f"{where}: its agent {recipe.component('agent').component.name!r} is a tuner that does not "
                           "learn a policy; there is nothing to transfer")
    if state is None:
        if built.agent.learns:
            status = folder.read_info().status or "?"
            raise TunekitError(
                f"{where}: the run holds no saved policy (no checkpoints/final.pt nor a periodic checkpoint; run status "
                f"{status!r}). Let the training finish (tunekit run --resume {path}) or train anew: "
                f"tunekit run {folder.recipe_path}"
            )
        return TrainedRun(folder, recipe, built, None, None)
    check_fingerprint(checkpoint, state["fingerprint"], built)
    loaded(checkpoint, "agent state", lambda: load_policy_weights(built.agent, state["agent"]))
    return TrainedRun(folder, recipe, built, checkpoint, state)
