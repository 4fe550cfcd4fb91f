"""Training: build what a recipe composes, train its agent, test it as it learns, evaluate it.

``train(recipe, folder, ...)`` is what ``tunekit run`` calls for a recipe with an ``[agent]``:

1. build the filter model (on the device), the observation (a PCA basis is fitted here and stored as
   ``observation.pt`` in the run folder), the weighted reward terms and the ``TuningEnv``;
2. set up the agent for the env (``Agent.setup(EnvSpec, seed)``); an agent that cannot drive the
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
``state_dict`` holds everything it needs).

``summary.json``: ``eval.*`` (``success_rate``, ``mean_steps`` and ``median_steps`` over the
tuned episodes, ``mean_steps_all`` over every episode with a failure counted at the step limit,
``oracle_steps_mean`` the z*-aware straight-line tuner that stops at the first passing state,
``steps_to_zstar`` the full steps to z* exactly (the old oracle), ``oracle_ratio`` = the tuned
episodes' mean steps over the oracle's on the same episodes, ``oracle_ratio_all`` = ``mean_steps_all``
over the oracle's mean, ...)
and ``train.*`` (``env_steps``, ``episodes``, ``seconds``, ``episodes_to_converge``: the training
episodes before the first test from which every later test succeeded in full, null unless at
least ``CONVERGE_MIN_TESTS`` such tests end the run; ``episodes_to_95`` / ``env_steps_to_95`` /
``seconds_to_95``: the training episodes, env steps and seconds completed before the first periodic
test, ``train.eval_episodes`` greedy episodes, in which at least 95 % of the episodes were tuned;
null when no test got there).
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from tunekit.agents.base import Agent, EnvSpec
from tunekit.env.build import env_from_recipe
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError
from tunekit.experiment.evaluation import evaluate
from tunekit.runfolder import RunFolder
from tunekit.settings import EvalSettings, held_out_problem
from tunekit.recipe import Recipe

CHECKPOINT_FORMAT = 1
DEFAULT_EPISODES = 400  # the paper's M_train, when [train] sets no budget
NUM_FIXED_STATES = 64  # states of the fixed Q-value set (the paper's Fig. 10b)
FIXED_STATES_SEED_OFFSET = 7_777_777
CONVERGE_MIN_TESTS = 5  # successful tests that must end a run for it to count as converged
WALL_CLOCK_KEYS = ("seconds", "env_steps_per_s")  # the only row fields that differ between identical runs


class StopTraining(Exception):
    """Raised by the counting env when an own-loop agent steps past the budget; ends training."""


# ---------------------------------------------------------------------------------------------
# building
# ---------------------------------------------------------------------------------------------


@dataclass
class Built:
    """Everything a recipe composes, built on one device."""

    recipe: Recipe
    filter_model: Any
    observation: Any
    rewards: dict[str, tuple[float, Any]]
    env: TuningEnv
    agent: Agent
    spec: EnvSpec
    device: torch.device


def build(recipe: Recipe, device: str, observation_state: dict[str, Any] | None = None,
          num_envs: int | None = None) -> Built:
    """Build filter, observation (loading ``observation_state`` instead of fitting), rewards, env, agent.

    Args:
        recipe: the validated recipe.
        device: torch device of every component.
        observation_state: a stored observation fit (PCA basis) to reuse.
        num_envs: override of ``[env].num_envs`` (evaluation needs no training batch).
    """
    for table in ("filter", "agent"):
        recipe.component(table)
    settings = {} if num_envs is None else {"num_envs": num_envs}
    try:
        env = env_from_recipe(recipe, device=device, observation_state=observation_state, **settings)
    except (KeyError, ValueError) as exc:  # a stored observation state that does not fit
        raise TunekitError(f"observation: the stored observation state does not fit this observation ({exc})") from None
    filter_model, observation, rewards = env.filter, env.observation, env.rewards
    spec = env_spec(env)
    agent_spec = recipe.component("agent")
    agent = agent_spec.build(device=device)
    if not isinstance(agent, Agent):
        raise TunekitError(f"[agent] kind = {agent_spec.component.name!r}: {type(agent).__name__} is not a tunekit Agent")
    try:
        agent.setup(spec, recipe.seed)
    except TunekitError as exc:
        raise TunekitError(f"[agent] kind = {agent_spec.component.name!r} cannot drive this environment: {exc}") from None
    return Built(recipe, filter_model, observation, rewards, env, agent, spec, torch.device(device))


def env_spec(env: TuningEnv) -> EnvSpec:
    """What an agent needs to know of ``env``: batch, screws, feature length, per-screw action bounds."""
    m = env.num_actions
    return EnvSpec(
        num_envs=env.num_envs,
        num_screws=m,
        observation_dim=int(env.observation.dim),
        num_points=int(env.filter.frequencies_mhz.numel()),
        max_steps=env.max_episode_length,
        step_size=float(env.step_size),
        action_low=-torch.ones(m, device=env.device),
        action_high=torch.ones(m, device=env.device),
        device=env.device,
        passband=env.spec.passband_mask(env.filter.frequencies_mhz.to(env.device)),
        filter_model=env.filter,
    )


def fingerprint(built: Built) -> dict[str, Any]:
    """What a checkpoint must agree on with the env it is loaded into."""
    f = built.filter_model.frequencies_mhz
    return {
        "filter": built.recipe.component("filter").resolved(),
        "agent": built.recipe.component("agent").component.name,
        "num_screws": built.spec.num_screws,
        "observation_dim": built.spec.observation_dim,
        "num_points": built.spec.num_points,
        "frequencies_mhz": [float(f[0]), float(f[-1])],
    }


# ---------------------------------------------------------------------------------------------
# env state (for bit-for-bit resume)
# ---------------------------------------------------------------------------------------------

def env_state(env: TuningEnv) -> dict[str, Any]:
    """The mutable state of a ``TuningEnv`` (CPU tensors)."""
    return env.state_dict()


def load_env_state(env: TuningEnv, state: dict[str, Any]) -> None:
    """Restore what ``env_state`` returned into an env built from the same recipe."""
    env.load_state_dict(state)


def rng_state() -> dict[str, Any]:
    out = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def load_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# ---------------------------------------------------------------------------------------------
# the loop's bookkeeping
# ---------------------------------------------------------------------------------------------


class TrainingLoop:
    """Counts, logs, tests and checkpoints a training run; the only state training has besides
    the agent and the env.

    ``record(...)`` is called once per ``env.step`` (by ``train`` or by the counting env of an
    own-loop agent). It writes one ``episode`` row per finished episode, runs the periodic tests
    when their episode count is reached, and checkpoints on schedule.
    """

    def __init__(self, built: Built, folder: RunFolder, writer, console=None):
        self.built, self.folder, self.writer, self.console = built, folder, writer, console
        recipe = built.recipe
        self.settings, self.eval_settings = recipe.train, recipe.eval
        budget_episodes, budget_steps = self.settings.episodes, self.settings.env_steps
        if budget_episodes is None and budget_steps is None:
            budget_episodes = DEFAULT_EPISODES
        self.budget_episodes, self.budget_env_steps = budget_episodes, budget_steps
        self.env_steps = 0
        self.episodes = 0
        self.vector_steps = 0
        self.metrics_rows = 0
        self.seconds_before = 0.0  # training time of earlier sessions (resume)
        self.tests: list[dict[str, Any]] = []  # {test, episodes, env_steps, seconds, success_rate}
        self.next_test_at = self.settings.eval_every_episodes
        self.next_checkpoint_at = self.settings.checkpoint_every_episodes
        self.stopped_early = False
        self._loss_sums: dict[str, torch.Tensor] = {}
        self._loss_count = 0
        self._session_start = time.perf_counter()
        self._rate_mark = (self._session_start, 0)
        self._progress = None
        self._last_progress = 0.0
        self._stats: dict[str, Any] = {}  # the last test's success rate and mean steps, for the progress bar
        self.fixed_states = self._fixed_states()
        self.pairs = None  # tunekit.transfer.recorder.PairRecorder when [train] record_pairs > 0

    # -- what own-loop agents read --------------------------------------------------------------
    @property
    def done(self) -> bool:
        if self.stopped_early:
            return True
        if self.budget_episodes is not None and self.episodes >= self.budget_episodes:
            return True
        return self.budget_env_steps is not None and self.env_steps >= self.budget_env_steps

    @property
    def remaining_env_steps(self) -> int | None:
        return None if self.budget_env_steps is None else max(self.budget_env_steps - self.env_steps, 0)

    @property
    def remaining_episodes(self) -> int | None:
        return None if self.budget_episodes is None else max(self.budget_episodes - self.episodes, 0)

    @property
    def seconds(self) -> float:
        return self.seconds_before + time.perf_counter() - self._session_start

    def log(self, scalars: dict[str, Any]) -> None:
        """Write an agent's own scalars (``{"loss/value": 0.3}``) to metrics.jsonl and TensorBoard."""
        values = {k: _number(v) for k, v in scalars.items()}
        self._write({"type": "agent", "env_steps": self.env_steps, "episodes": self.episodes, **values})
        for key, value in values.items():
            if value is not None:
                self.writer.add_scalar(f"agent/{key}", value, self.env_steps)

    # -- budget shown as progress -----------------------------------------------------------------
    @property
    def unit(self) -> str:
        return "episodes" if self.budget_episodes is not None else "env steps"

    @property
    def total(self) -> int:
        return self.budget_episodes if self.budget_episodes is not None else self.budget_env_steps

    @property
    def completed(self) -> int:
        return self.episodes if self.budget_episodes is not None else self.env_steps

    # -- per step -------------------------------------------------------------------------------
    def record(self, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, Any],
               losses: dict[str, torch.Tensor] | None = None) -> None:
        """Account for one vector step."""
        n = int(dones.shape[0])
        self.env_steps += n
        self.vector_steps += 1
        if self.pairs is not None:
            self.pairs.record(self.built.env)
        if losses:
            for key, value in losses.items():
                self._loss_sums[key] = self._loss_sums.get(key, 0.0) + value.detach()
            self._loss_count += 1
        finished = extras.get("episode_env_ids")
        if finished is None:
            finished = dones.nonzero().squeeze(1)
        if finished.numel() > 0:
            self._episode_rows(finished, extras["episode"])
        if self.episodes >= self.next_test_at:
            self.test()
            self.next_test_at = (self.episodes // self.settings.eval_every_episodes + 1) * self.settings.eval_every_episodes
        if self.episodes >= self.next_checkpoint_at or self.done:
            every = self.settings.checkpoint_every_episodes
            self.next_checkpoint_at = (self.episodes // every + 1) * every
            if not self.done:  # the end of training writes final.pt instead
                self.checkpoint("last")
        self._show_progress()

    def _episode_rows(self, env_ids: torch.Tensor, info: dict[str, torch.Tensor]) -> None:
        """One row per finished episode; ``info`` holds ``(k,)`` tensors for the ``(k,)`` env ids."""
        names = list(self.built.rewards)
        k = env_ids.numel()
        picked = {key: v.tolist() for key, v in info.items()
                  if isinstance(v, torch.Tensor) and v.dim() == 1 and v.shape[0] == k}
        losses = {key: float(v / self._loss_count) for key, v in self._loss_sums.items()} if self._loss_count else {}
        self._loss_sums, self._loss_count = {}, 0
        q_fixed = self._q_fixed()
        rows = []
        for j, env_id in enumerate(env_ids.tolist()):
            if self.budget_episodes is not None and self.episodes >= self.budget_episodes:
                break  # episodes beyond the budget that ended on the same step are not counted
            self.episodes += 1
            row = {
                "type": "episode", "episode": self.episodes, "env_steps": self.env_steps, "env": env_id,
                "steps": int(picked["steps"][j]), "return": picked["return"][j], "success": bool(picked["success"][j]),
                "limit_hits": int(picked["limit_hits"][j]),
                "final_return_loss_db": picked["worst_return_loss_db"][j],
                **{f"reward/{name}": picked[f"reward/{name}"][j] for name in names if f"reward/{name}" in picked},
                **losses,
            }
            if q_fixed is not None:
                row["q_fixed"] = q_fixed
            self._write(row)
            rows.append(row)
        if rows:
            step = self.env_steps
            self.writer.add_scalar("train/episode_steps", statistics.fmean(r["steps"] for r in rows), step)
            self.writer.add_scalar("train/episode_return", statistics.fmean(r["return"] for r in rows), step)
            self.writer.add_scalar("train/success", statistics.fmean(float(r["success"]) for r in rows), step)
            self.writer.add_scalar("train/episodes", self.episodes, step)
            for name in names:
                key = f"reward/{name}"
                if key in rows[0]:
                    self.writer.add_scalar(f"train/{key}", statistics.fmean(r[key] for r in rows), step)
            for key, value in losses.items():
                self.writer.add_scalar(f"train/{key}", value, step)
            if q_fixed is not None:
                self.writer.add_scalar("train/q_fixed", q_fixed, step)

    def _fixed_states(self) -> TensorDict:
        """Start states of seeded episodes no agent trains or tests on: the Q-value set of Fig. 10b."""
        env = self.built.env.spawn(num_envs=NUM_FIXED_STATES, seed=self.built.recipe.seed + FIXED_STATES_SEED_OFFSET,
                                   auto_reset=False, randomize_units=False)
        return env.get_observations().clone()

    def _q_fixed(self) -> float | None:
        q = self.built.agent.q_values(self.fixed_states)
        return None if q is None else float(q.mean())

    # -- periodic tests ---------------------------------------------------------------------------
    def test(self) -> dict[str, Any]:
        """Greedy test episodes from this test's seeded starts; one ``test`` row."""
        k = len(self.tests)
        settings = EvalSettings(
            episodes=self.settings.eval_episodes,
            max_steps=self.eval_settings.max_steps,
            seed=self.eval_settings.seed + 1 + k,
            units=self.eval_settings.units,
            unit_seeds=self.eval_settings.unit_seeds,
            num_units=self.eval_settings.num_units,
            num_envs=min(self.eval_settings.num_envs, self.settings.eval_episodes),
        )
        result = evaluate(self.built.env, self.built.agent, settings)
        seconds = self.seconds
        entry = {"test": k, "episodes": self.episodes, "env_steps": self.env_steps, "seconds": seconds,
                 "success_rate": result["success_rate"]}
        self.tests.append(entry)
        per = result["per_episode"]
        row = {
            "type": "test", "test": k, "episode": self.episodes, "env_steps": self.env_steps,
            "success_rate": result["success_rate"], "mean_steps": _finite(result["steps_mean"]),
            "median_steps": _finite(result["steps_median"]), "mean_steps_all": result["steps_all_mean"],
            "return_mean": result["return_mean"], "final_return_loss_db_mean": result["final_return_loss_db_mean"],
            "steps": per["steps"], "success": per["success"], "seconds": round(seconds, 3),
        }
        q_fixed = self._q_fixed()
        if q_fixed is not None:
            row["q_fixed"] = q_fixed
        self._write(row)
        step = self.env_steps
        self.writer.add_scalar("test/success_rate", result["success_rate"], step)
        self.writer.add_scalar("test/mean_steps_all", result["steps_all_mean"], step)
        if row["mean_steps"] is not None:
            self.writer.add_scalar("test/mean_steps", row["mean_steps"], step)
        self.writer.add_scalar("test/success_rate_by_episode", result["success_rate"], self.episodes)
        self._stats = {"success_rate": result["success_rate"], "mean_steps": result["steps_all_mean"]}
        from tunekit.events import publish_test

        publish_test(self.completed, {"success_rate": result["success_rate"], "mean_steps": result["steps_all_mean"],
                                      "episodes": self.episodes, "env_steps": self.env_steps})
        target = self.settings.stop_at_success_rate
        if target is not None and result["success_rate"] >= target:
            self.stopped_early = True
        return row

    # -- output -----------------------------------------------------------------------------------
    def _write(self, row: dict[str, Any]) -> None:
        self.folder.log(row)
        self.metrics_rows += 1

    def attach_progress(self, progress) -> None:
        self._progress = progress

    def _show_progress(self, force: bool = False) -> None:
        if self._progress is None:
            return
        now = time.perf_counter()
        if not force and now - self._last_progress < 0.2:
            return
        self._last_progress = now
        mark_time, mark_steps = self._rate_mark
        rate = (self.env_steps - mark_steps) / max(now - mark_time, 1e-9)
        if now - mark_time > 5.0:
            self._rate_mark = (now, self.env_steps)
        self._progress.update(self.completed, steps_per_s=rate, **self._stats)

    # -- checkpoints --------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "env_steps": self.env_steps, "episodes": self.episodes, "vector_steps": self.vector_steps,
            "metrics_rows": self.metrics_rows, "seconds": self.seconds, "tests": list(self.tests),
            "next_test_at": self.next_test_at, "next_checkpoint_at": self.next_checkpoint_at,
            "stopped_early": self.stopped_early,
            "loss_sums": {k: v.cpu() for k, v in self._loss_sums.items()}, "loss_count": self._loss_count,
            "stats": dict(self._stats),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env_steps, self.episodes = int(state["env_steps"]), int(state["episodes"])
        self.vector_steps, self.metrics_rows = int(state["vector_steps"]), int(state["metrics_rows"])
        self.seconds_before = float(state["seconds"])
        self._session_start = time.perf_counter()
        self._rate_mark = (self._session_start, self.env_steps)
        self.tests = list(state["tests"])
        self.next_test_at, self.next_checkpoint_at = int(state["next_test_at"]), int(state["next_checkpoint_at"])
        self.stopped_early = bool(state["stopped_early"])
        device = self.built.device
        self._loss_sums = {k: v.to(device) for k, v in state["loss_sums"].items()}
        self._loss_count = int(state["loss_count"])
        self._stats = dict(state.get("stats", {}))

    def checkpoint(self, tag: str) -> Path:
        built = self.built
        state = {
            "format": CHECKPOINT_FORMAT,
            "fingerprint": fingerprint(built),
            "agent": built.agent.state_dict(),
            "observation": built.observation.state_dict(),
            "env": env_state(built.env),
            "loop": self.state_dict(),
            "rng": rng_state(),
        }
        if self.pairs is not None:
            self.pairs.save()
        return self.folder.save_checkpoint(state, tag)


def _number(value: Any) -> float | None:
    if isinstance(value, torch.Tensor):
        value = value.item()
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _finite(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else value


# ---------------------------------------------------------------------------------------------
# the counting env of own-loop agents
# ---------------------------------------------------------------------------------------------


class CountingEnv:
    """The training env as an own-loop agent sees it: every ``step`` is recorded by the loop.

    Attributes not defined here (``num_envs``, ``num_actions``, ``device``, ``cfg``, ...) are the
    wrapped env's; ``episode_length_buf`` is shared with it (rsl-rl randomises it in place).
    """

    def __init__(self, env: TuningEnv, loop: TrainingLoop):
        self.__dict__["env"], self.__dict__["loop"] = env, loop

    def __getattr__(self, name: str):
        return getattr(self.env, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self.env, name, value)

    def step(self, actions: torch.Tensor):
        if self.loop.done:
            raise StopTraining("the training budget is spent")
        obs, rewards, dones, extras = self.env.step(actions)
        self.loop.record(rewards, dones, extras)
        return obs, rewards, dones, extras


# ---------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------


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
    state = _load_checkpoint(path)
    saved = state["fingerprint"]
    filter_now = recipe.component("filter").resolved()
    if saved["filter"] != filter_now:
        raise TunekitError(
            f"checkpoint {str(path)!r} was trained on another filter ({_describe_table(saved['filter'])}) than this "
            f"run's recipe ({_describe_table(filter_now)}); it cannot continue this run"
        )
    agent_now = recipe.component("agent").component.name
    if saved["agent"] != agent_now:
        raise TunekitError(f"checkpoint {str(path)!r} holds a {saved['agent']!r} agent, this run's recipe a {agent_now!r} agent")
    return path


def _describe_table(table: dict[str, Any]) -> str:
    head = [f"kind = {table.get('kind')!r}"]
    if "preset" in table:
        head.append(f"preset = {table['preset']!r}")
    return ", ".join(head)


def _load_checkpoint(path: Path) -> dict[str, Any]:
    from tunekit.safety import load_tensors

    state = load_tensors(path, "checkpoint")
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT or "fingerprint" not in state:
        raise TunekitError(f"{str(path)!r} is not a tunekit training checkpoint (format {CHECKPOINT_FORMAT})")
    return state


def _parameters_set(value: Any) -> Any:
    """A table less its unset (None) parameters, so a parameter added since a checkpoint was saved,
    left at its default, does not make the checkpoint look like another filter's."""
    return {k: v for k, v in value.items() if v is not None} if isinstance(value, dict) else value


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


def train(recipe: Recipe, folder: RunFolder, device: str = "cpu", console=None, resume: bool = False,
          progress: bool = True, built: Built | None = None) -> dict[str, Any]:
    """Train and evaluate ``recipe``'s agent into ``folder``; returns the summary (see module doc).

    ``built`` is what ``preflight`` built for a new run (seeded as training seeds); without it the
    recipe is built here.
    """
    from torch.utils.tensorboard import SummaryWriter

    from tunekit.experiment.progress import TrainingProgress

    threads = recipe.train.torch_threads
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        state = None
        if resume:
            path = check_resumable(recipe, folder)
            state = _load_checkpoint(path)
        elif built is None:
            torch.manual_seed(recipe.seed)
        if built is None or state is not None:
            observation_state = state["observation"] if state else _stored_observation(folder)
            built = build(recipe, device, observation_state=observation_state)
        if state is not None:
            check_fingerprint(path, state["fingerprint"], built)
            built.agent.load_state_dict(state["agent"])
            load_env_state(built.env, state["env"])
        else:
            _store_observation(folder, built.observation)
        writer = SummaryWriter(log_dir=str(folder.path), purge_step=(state["loop"]["env_steps"] + 1) if state else None,
                               flush_secs=10)
        try:
            loop = TrainingLoop(built, folder, writer, console)
            if state is not None:
                loop.load_state_dict(state["loop"])
                keep = loop.metrics_rows
                counter = iter(range(keep))
                folder.truncate_metrics(lambda record: next(counter, None) is not None)
                load_rng_state(state["rng"])
            from tunekit.transfer.recorder import recorder_for

            loop.pairs = recorder_for(built, folder, loop)
            agent = built.agent
            if agent.learns and not loop.done:
                with TrainingProgress(loop.total, loop.unit, console=_progress_console(console, progress)) as bar:
                    loop.attach_progress(bar)
                    if hasattr(agent, "train_with"):
                        try:
                            agent.train_with(CountingEnv(built.env, loop), loop)
                        except StopTraining:
                            pass
                    else:
                        _step_loop(built, loop)
                    loop._show_progress(force=True)
            if agent.learns:
                loop.checkpoint("final")
            summary = _finish(built, folder, loop, writer)
        finally:
            writer.close()
        return summary
    finally:
        torch.set_num_threads(previous_threads)


def _progress_console(console, show: bool):
    if not show:
        from rich.console import Console

        return Console(stderr=True, quiet=True)
    return console


def _step_loop(built: Built, loop: TrainingLoop) -> None:
    """The loop of agents driven step by step (DDPG, TD3, DQN)."""
    env, agent = built.env, built.agent
    obs = env.get_observations()
    while not loop.done:
        actions = agent.act(obs, explore=True)
        next_obs, rewards, dones, extras = env.step(actions)
        # Only a met spec ends the MDP; a time-out bootstraps from the state it cut off.
        terminated = extras["terminated"] & dones
        losses = agent.observe(obs, actions, rewards, extras["final_observation"], terminated, dones)
        if dones.any():
            agent.reset(dones.nonzero().squeeze(1))
        loop.record(rewards, dones, extras, losses)
        obs = next_obs


def _stored_observation(folder: RunFolder) -> dict[str, Any] | None:
    path = folder.path / "observation.pt"
    if not path.exists():
        return None
    from tunekit.safety import load_tensors

    state = load_tensors(path, "observation fit")
    if not isinstance(state, dict):
        raise TunekitError(f"observation fit {str(path)!r} holds a {type(state).__name__}, not the dict tunekit writes")
    return state


def _store_observation(folder: RunFolder, observation) -> None:
    import os

    state = observation.state_dict()
    path = folder.path / "observation.pt"
    tmp = path.with_name(".observation.pt.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------
# the end of a run
# ---------------------------------------------------------------------------------------------


def _finish(built: Built, folder: RunFolder, loop: TrainingLoop, writer) -> dict[str, Any]:
    result = evaluate(built.env, built.agent, built.recipe.eval)
    summary = {
        "agent": built.recipe.component("agent").component.name,
        "filter": _describe_table(built.recipe.component("filter").resolved()),
        "eval": eval_summary(result),
        "train": train_summary(loop, built.agent.learns),
    }
    for key, value in summary["eval"].items():
        if isinstance(value, int | float) and value is not None and math.isfinite(value):
            writer.add_scalar(f"eval/{key}", value, loop.env_steps)
    folder.log({"type": "eval", "env_steps": loop.env_steps, "episode": loop.episodes,
                **{k: v for k, v in result.items() if k != "per_episode"}, "per_episode_steps": result["per_episode"]["steps"]})
    try:
        from tunekit.experiment.plots import plot_run

        summary["plots"] = [p.name for p in plot_run(folder, built)]
    except Exception as exc:  # a plot must never cost a finished run its summary
        summary["plots_error"] = f"{type(exc).__name__}: {exc}"
    return summary


def eval_summary(result: dict[str, Any]) -> dict[str, Any]:
    """The ``eval`` block of summary.json from an ``evaluate`` result."""
    per = result["per_episode"]
    out = {
        "success_rate": result["success_rate"],
        "mean_steps": _finite(result["steps_mean"]),
        "median_steps": _finite(result["steps_median"]),
        "p90_steps": _finite(result["steps_p90"]),
        "mean_steps_all": result["steps_all_mean"],
        "episodes": result["episodes"],
        "units": result["units"],
        "num_units": result["num_units"],
        "max_steps": result["max_steps"],
        "seed": result["seed"],
        "final_return_loss_db_mean": result["final_return_loss_db_mean"],
        "limit_hits_mean": result["limit_hits_mean"],
        "return_mean": result["return_mean"],
    }
    if "oracle_steps_mean" in result:
        ok = [i for i, s in enumerate(per["success"]) if s]
        oracle_ok = [max(per["oracle_steps"][i], 1) for i in ok]
        out["oracle_steps_mean"] = result["oracle_steps_mean"]
        out["oracle_steps_p90"] = result["oracle_steps_p90"]
        out["steps_to_zstar"] = result["steps_to_zstar_mean"]
        # Mean steps of the successful episodes over the oracle's mean on the same episodes.
        out["oracle_ratio"] = (statistics.fmean(per["steps"][i] for i in ok) / statistics.fmean(oracle_ok)) if ok else None
        # Mean steps of all episodes (a failure counted at the step limit) over the oracle's mean.
        out["oracle_ratio_all"] = result["steps_all_mean"] / max(result["oracle_steps_mean"], 1e-9)
        out["steps_over_oracle_mean"] = _finite(result["steps_over_oracle_mean"])
        out["steps_over_oracle_median"] = _finite(result["steps_over_oracle_median"])
    return out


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


# ---------------------------------------------------------------------------------------------
# re-evaluating a trained run (tunekit eval)
# ---------------------------------------------------------------------------------------------


def load_trained(run_dir: str | Path, device: str = "cpu") -> tuple[Built, Path | None]:
    """The components of a finished (or interrupted) run with its trained agent's weights loaded.

    Returns:
        the built components (a single env) and the checkpoint used (None for agents that do not learn).
    """
    from tunekit.recipe import load_recipe

    folder = RunFolder.open(run_dir)
    if not folder.recipe_path.exists():
        raise TunekitError(f"run {str(folder.path)!r} has no recipe.toml, so its agent cannot be rebuilt")
    recipe = load_recipe(folder.recipe_path)
    if not recipe.has("agent"):
        raise TunekitError(f"run {str(folder.path)!r} trained no agent (its recipe has no [agent]); there is nothing to evaluate")
    path = folder.policy_checkpoint()
    state = _load_checkpoint(path) if path is not None else None
    observation_state = state["observation"] if state else _stored_observation(folder)
    built = build(recipe, device, observation_state=observation_state, num_envs=1)
    if state is None:
        if built.agent.learns:
            raise TunekitError(f"run {str(folder.path)!r} has no checkpoint, so there is no trained policy to evaluate")
        return built, None
    check_fingerprint(path, state["fingerprint"], built)
    load_policy_weights(built.agent, state["agent"])
    return built, path


def load_policy_weights(agent: Agent, agent_state: dict[str, Any]) -> None:
    """Load a checkpoint's networks into ``agent`` for acting: without replay and optimisers where the
    agent can leave them out (``load_state_dict(..., weights_only=True)``)."""
    import inspect

    if "weights_only" in inspect.signature(agent.load_state_dict).parameters:
        agent.load_state_dict(agent_state, weights_only=True)
    else:
        agent.load_state_dict(agent_state)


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

    from tunekit.runfolder import write_json_atomic

    built, checkpoint = load_trained(run_dir, device)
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
        "eval": eval_summary(result),
        "per_episode": result["per_episode"],
    }
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    path = Path(run_dir) / f"eval-{stamp}.json"
    suffix = 2
    while path.exists():
        path = Path(run_dir) / f"eval-{stamp}-{suffix}.json"
        suffix += 1
    write_json_atomic(path, out)
    out["path"] = str(path)
    return out
