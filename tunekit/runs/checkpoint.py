"""Checkpoints of a training run: what they hold, how they are checked against a recipe, the stored
observation fit, and the RNG and env state that make a resume continue bit for bit.

A checkpoint (``checkpoints/last.pt``, ``checkpoints/final.pt``) is a dict: ``format``
(``CHECKPOINT_FORMAT``), ``fingerprint`` (``tunekit.runs.build.fingerprint``), ``agent``,
``observation``, ``env``, ``loop`` (``TrainingLoop.state_dict``) and ``rng``.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import torch
from pydantic import AfterValidator, Field, field_validator

from tunekit.contracts import AgentProtocol
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError
from tunekit.limits import MAX_SWEEP_POINTS
from tunekit.recipe import Recipe
from tunekit.records import Record, validate_record
from tunekit.runfolder import RunFolder
from tunekit.runs.build import Built, fingerprint, resolved_tables
from tunekit.safety import load_tensors
from tunekit.writing import save_tensors_atomic

CHECKPOINT_FORMAT = 1
OBSERVATION_FILE = "observation.pt"  # the observation fit of a run, next to its checkpoints


def _a_table(value: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(value.get("kind"), str):
        raise ValueError("must be a resolved component table with a 'kind' (text)")
    return value


def _tensors(value: dict[str, Any]) -> dict[str, Any]:
    bad = [k for k, v in value.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise ValueError(f"must map names to tensors; {bad[0]!r} holds a {type(value[bad[0]]).__name__}")
    return value


ComponentTableRecord = Annotated[dict[str, Any], AfterValidator(_a_table)]


class Fingerprint(Record):
    """What a checkpoint must agree on with the env it is loaded into (``tunekit.runs.build.fingerprint``).

    ``observation`` and ``rewards`` are absent from checkpoints written before they were recorded.
    """

    filter: ComponentTableRecord
    agent: str
    num_screws: Annotated[int, Field(ge=1)]
    observation_dim: Annotated[int, Field(ge=1)]
    num_points: Annotated[int, Field(ge=2, le=MAX_SWEEP_POINTS)]
    frequencies_mhz: Annotated[list[float], Field(min_length=2, max_length=2)]
    observation: ComponentTableRecord | None = None
    rewards: dict[str, ComponentTableRecord] | None = None


class LoopState(Record):
    """The training loop's counters (``TrainingLoop.state_dict``)."""

    env_steps: Annotated[int, Field(ge=0)]
    episodes: Annotated[int, Field(ge=0)]
    metrics_rows: Annotated[int, Field(ge=0)]
    seconds: Annotated[float, Field(ge=0)]
    tests: list[dict[str, Any]]
    next_test_at: Annotated[int, Field(ge=0)]
    next_checkpoint_at: Annotated[int, Field(ge=0)]
    stopped_early: bool
    loss_sums: Annotated[dict[str, Any], AfterValidator(_tensors)]
    loss_count: Annotated[int, Field(ge=0)]
    stats: dict[str, Any] = {}


class Checkpoint(Record):
    """A training checkpoint (module docstring). ``env``, ``loop`` and ``rng`` are what a resume needs
    besides the policy; ``observation`` is None for an observation without a fit."""

    format: int
    fingerprint: Fingerprint
    agent: dict[str, Any]
    observation: dict[str, Any] | None = None
    env: dict[str, Any] | None = None
    loop: LoopState | None = None
    rng: dict[str, Any] | None = None

    @field_validator("format")
    @classmethod
    def _known_format(cls, value: int) -> int:
        if value != CHECKPOINT_FORMAT:
            raise ValueError(f"is not {CHECKPOINT_FORMAT}, the checkpoint format this tunekit reads")
        return value


RESUME_KEYS = ("env", "loop", "rng")  # what a resume needs besides the policy


def load_checkpoint(path: Path) -> dict[str, Any]:
    """The content of the training checkpoint ``path``, checked against ``Checkpoint``; a clear error for
    any other file (a ``RecordError`` naming the key that is wrong)."""
    state = load_tensors(path, "checkpoint")
    if not isinstance(state, dict) or "fingerprint" not in state or "format" not in state:
        raise TunekitError(f"{str(path)!r} is not a tunekit training checkpoint (format {CHECKPOINT_FORMAT}): it "
                           f"holds {_shape_of(state)}, not the dict of format, fingerprint, agent, ... tunekit writes")
    record = validate_record(state, Checkpoint, "checkpoint", path, hint="It is not a checkpoint this tunekit wrote")
    return {**state, "fingerprint": record.fingerprint.model_dump(exclude_unset=True)}


def _shape_of(value: Any) -> str:
    if isinstance(value, dict):
        keys = ", ".join(map(repr, list(value)[:6]))
        return f"a dict of {keys or 'nothing'}"
    return f"a {type(value).__name__}"


def loaded(path: Path | str, what: str, load: Callable[[], Any]) -> Any:
    """``load()`` (an agent's, env's or loop's ``load_state_dict``), its failure on a checkpoint's content
    reported as a ``TunekitError`` naming the checkpoint and ``what`` was loaded."""
    try:
        return load()
    except TunekitError as exc:
        raise TunekitError(f"checkpoint {str(path)!r}: {exc}") from None
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as exc:
        detail = " ".join(line.strip() for line in str(exc).splitlines()[:2] if line.strip())[:300]
        raise TunekitError(f"checkpoint {str(path)!r}: its {what} does not load ({type(exc).__name__}: {detail}); it "
                           "was written by another tunekit or agent, or is damaged") from None


def describe_table(table: dict[str, Any]) -> str:
    """``kind = 'coupling-matrix', preset = 'paper-4'``: a component table in a message or summary."""
    head = [f"kind = {table.get('kind')!r}"]
    if "preset" in table:
        head.append(f"preset = {table['preset']!r}")
    return ", ".join(head)


def _parameters_set(value: Any) -> Any:
    """A table less its unset (None) parameters, so a parameter added since a checkpoint was saved,
    left at its default, does not make the checkpoint look like another filter's."""
    return {k: v for k, v in value.items() if v is not None} if isinstance(value, dict) else value


def table_changes(saved: dict[str, Any], now: dict[str, Any]) -> str:
    """``key: saved -> now`` for each key in which two resolved tables differ (unset keys ignored)."""
    saved, now = _parameters_set(saved), _parameters_set(now)
    keys = [*saved, *(k for k in now if k not in saved)]
    return ", ".join(f"{k}: {saved.get(k, '(none)')!r} -> {now.get(k, '(none)')!r}" for k in keys
                     if saved.get(k) != now.get(k))


def check_fingerprint(path: Path | str, saved: dict[str, Any], built: Built) -> None:
    """Refuse a checkpoint whose filter, agent or observation shape differs from ``built``."""
    now = fingerprint(built)
    for key, label in (("num_screws", "screws"), ("observation_dim", "observation features"),
                       ("num_points", "sweep points"), ("agent", "agent kind"), ("filter", "filter")):
        if _parameters_set(saved.get(key)) != _parameters_set(now[key]):
            raise TunekitError(
                f"checkpoint {str(path)!r} does not fit this recipe: its {label} {saved.get(key)!r} differ from "
                f"{now[key]!r}; it was trained on another filter or observation"
            )
    if "observation" in saved and _parameters_set(saved["observation"]) != _parameters_set(now["observation"]):
        raise TunekitError(f"checkpoint {str(path)!r} does not fit this recipe: it was trained on another observation "
                           f"({table_changes(saved['observation'], now['observation'])})")


def check_resumable(recipe: Recipe, folder: RunFolder) -> Path:
    """The checkpoint to resume from, or a ``TunekitError`` saying why this run cannot be resumed.

    Runs before anything in the folder is touched.
    """
    if not recipe.has("agent"):
        raise TunekitError(f"run {str(folder.path)!r} trains no agent (its recipe has no [agent]); there is nothing to resume")
    path = folder.latest_checkpoint()
    if path is None:
        raise TunekitError(
            f"run {str(folder.path)!r} has no checkpoint to resume from (it stopped before the first one, "
            f"every train.checkpoint_every_episodes = {recipe.train.checkpoint_every_episodes} episodes); "
            f"start it anew with: tunekit run {folder.recipe_path}"
        )
    state = load_checkpoint(path)
    lacking = [key for key in RESUME_KEYS if state.get(key) is None]
    if lacking:
        raise TunekitError(f"checkpoint {str(path)!r} lacks {', '.join(map(repr, lacking))}, which a resume needs "
                           f"(it holds {', '.join(map(repr, state))}); it was not written by a training run. Start the "
                           f"run anew with: tunekit run {folder.recipe_path}")
    saved = state["fingerprint"]
    filter_now = recipe.component("filter").resolved()
    if saved["filter"] != filter_now:
        raise TunekitError(
            f"checkpoint {str(path)!r} was trained on another filter ({describe_table(saved['filter'])}) than this "
            f"run's recipe ({describe_table(filter_now)}); it cannot continue this run"
        )
    agent_now = recipe.component("agent").component.name
    if saved["agent"] != agent_now:
        raise TunekitError(f"checkpoint {str(path)!r} holds a {saved['agent']!r} agent, this run's recipe a {agent_now!r} agent")
    rewards_now = resolved_tables(recipe)["rewards"]
    if "rewards" in saved and saved["rewards"] != rewards_now:
        names = [*saved["rewards"], *(n for n in rewards_now if n not in saved["rewards"])]
        changes = "; ".join(f"reward.{n}: " + (table_changes(saved["rewards"][n], rewards_now[n])
                                               if n in saved["rewards"] and n in rewards_now
                                               else ("added" if n in rewards_now else "dropped"))
                            for n in names if saved["rewards"].get(n) != rewards_now.get(n))
        raise TunekitError(f"checkpoint {str(path)!r} was trained with other reward terms than this run's recipe "
                           f"({changes}); it cannot continue this run")
    return path


def load_policy_weights(agent: AgentProtocol, agent_state: dict[str, Any]) -> None:
    """Load a checkpoint's networks into ``agent`` for acting: without replay and optimisers where the
    agent can leave them out (``load_state_dict(..., weights_only=True)``)."""
    if "weights_only" in inspect.signature(agent.load_state_dict).parameters:
        agent.load_state_dict(agent_state, weights_only=True)
    else:
        agent.load_state_dict(agent_state)


# -- the observation fit ------------------------------------------------------------------------


def stored_observation(folder: RunFolder) -> dict[str, Any] | None:
    """The observation fit a run stored (``observation.pt``), or None when it has none."""
    path = folder.inside(OBSERVATION_FILE, "observation fit")
    if not path.exists():
        return None
    state = load_tensors(path, "observation fit")
    if not isinstance(state, dict):
        raise TunekitError(f"observation fit {str(path)!r} holds a {type(state).__name__}, not the dict tunekit writes")
    return state


def store_observation(folder: RunFolder, observation) -> None:
    """Write ``observation``'s fit into the run folder (atomically)."""
    save_tensors_atomic(folder.inside(OBSERVATION_FILE, "observation fit"), observation.state_dict())


# -- env and RNG state (for bit-for-bit resume) -----------------------------------------------------


def env_state(env: TuningEnv) -> dict[str, Any]:
    """The mutable state of a ``TuningEnv`` (CPU tensors)."""
    return env.state_dict()


def load_env_state(env: TuningEnv, state: dict[str, Any]) -> None:
    """Restore what ``env_state`` returned into an env built from the same recipe."""
    env.load_state_dict(state)


def rng_state() -> dict[str, Any]:
    """torch's CPU (and, once initialised, CUDA) RNG states."""
    out = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def load_rng_state(state: dict[str, Any]) -> None:
    """Restore what ``rng_state`` returned."""
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
