"""The bookkeeping of a training run: ``TrainingLoop`` counts, logs, tests and checkpoints, and
``CountingEnv`` is the training env as an own-loop agent (PPO) sees it.

The loop API an own-loop agent sees (``TrainingLoop``): ``loop.done`` (budget spent or early
stop), ``loop.remaining_env_steps`` / ``loop.remaining_episodes`` (None when that budget is not
set), ``loop.env_steps``, ``loop.episodes``, ``loop.folder`` (the ``RunFolder``, for its own
logs), ``loop.log({name: value})`` for its own scalars. Its checkpoints are taken between env
steps, so a resumed own-loop agent continues from its saved weights (bit for bit only if its
``state_dict`` holds everything it needs).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from tunekit.contracts import finite_or_none
from tunekit.env.evaluation import evaluate
from tunekit.env.tuning_env import TuningEnv
from tunekit.events import publish, publish_test, trace_payload, watched
from tunekit.runfolder import RunFolder
from tunekit.runs.build import Built, fingerprint
from tunekit.experiment.progress import TrainingProgress
from tunekit.runs.checkpoint import CHECKPOINT_FORMAT, env_state, load_rng_state, loaded, rng_state
from tunekit.runs.loop import step_loop
from tunekit.settings import EvalSettings

DEFAULT_EPISODES = 400  # the paper's M_train, when [train] sets no budget
NUM_FIXED_STATES = 64  # states of the fixed Q-value set (the paper's Fig. 10b)
FIXED_STATES_SEED_OFFSET = 7_777_777
WALL_CLOCK_KEYS = ("seconds", "env_steps_per_s")  # the only row fields that differ between identical runs
WATCH_SWEEP_EVERY_S = 0.25  # how often watchers (tunekit view) are shown env 0's sweep


class StopTraining(Exception):
    """Raised by the counting env when an own-loop agent steps past the budget; ends training."""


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
        self._last_watch = 0.0
        if watched():
            model = built.filter_model
            publish("train.start", {
                "run": str(folder.path), "recipe": recipe.name, "agent": recipe.component("agent").component.name,
                "unit": self.unit, "total": self.total, "num_envs": int(built.env.num_envs),
                "spec": {"passband_mhz": list(model.spec.passband_mhz), "return_loss_db": model.spec.return_loss_db},
                "screw_names": list(model.screw_names), "screw_low": model.screw_low.tolist(),
                "screw_high": model.screw_high.tolist()})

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
        if watched() and time.perf_counter() - self._last_watch >= WATCH_SWEEP_EVERY_S:
            self._publish_sweep()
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
                 "success_rate": result.success_rate}
        self.tests.append(entry)
        per = result.per_episode
        row = {
            "type": "test", "test": k, "episode": self.episodes, "env_steps": self.env_steps,
            "success_rate": result.success_rate, "mean_steps": finite_or_none(result.steps_mean),
            "median_steps": finite_or_none(result.steps_median), "mean_steps_all": result.steps_all_mean,
            "return_mean": result.return_mean, "final_return_loss_db_mean": result.final_return_loss_db_mean,
            "steps": per.steps, "success": per.success, "seconds": round(seconds, 3),
        }
        q_fixed = self._q_fixed()
        if q_fixed is not None:
            row["q_fixed"] = q_fixed
        self._write(row)
        step = self.env_steps
        self.writer.add_scalar("test/success_rate", result.success_rate, step)
        self.writer.add_scalar("test/mean_steps_all", result.steps_all_mean, step)
        if row["mean_steps"] is not None:
            self.writer.add_scalar("test/mean_steps", row["mean_steps"], step)
        self.writer.add_scalar("test/success_rate_by_episode", result.success_rate, self.episodes)
        self._stats = {"success_rate": result.success_rate, "mean_steps": result.steps_all_mean}
        publish_test(self.completed, {"success_rate": result.success_rate, "mean_steps": result.steps_all_mean,
                                      "episodes": self.episodes, "env_steps": self.env_steps})
        target = self.settings.stop_at_success_rate
        if target is not None and result.success_rate >= target:
            self.stopped_early = True
        return row

    # -- output -----------------------------------------------------------------------------------
    def _write(self, row: dict[str, Any]) -> None:
        self.folder.log(row)
        self.metrics_rows += 1
        if watched():
            publish("train.row", row)

    def _publish_sweep(self) -> None:
        """``train.sweep``: env 0's screws and sweep now, measured again without bench effects (the
        filter model is deterministic; the RNG is left as it was, so watching changes no result)."""
        self._last_watch = time.perf_counter()
        env, model = self.built.env, self.built.filter_model
        with torch.no_grad(), torch.random.fork_rng(devices=[]):
            screws = env.screws[:1]
            sweep = model.measure(screws.to(model.dtype), env.units[:1])
        trace = trace_payload(sweep.frequencies_mhz.cpu().numpy(), sweep.s11[0].cpu().numpy(),
                              None if sweep.s21 is None else sweep.s21[0].cpu().numpy(), model.spec.passband_mhz)
        margin = float(model.spec.margin_db(sweep)[0])
        publish("train.sweep", {"env_steps": self.env_steps, "episodes": self.episodes, "episode_step": int(env.episode_steps[0]),
                                "positions": screws[0].cpu().double().tolist(), "margin_db": margin,
                                "worst_return_loss_db": float(model.spec.worst_return_loss_db(sweep)[0]), "trace": trace})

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

    # -- the run ----------------------------------------------------------------------------------
    def run(self, console=None) -> None:
        """Train the agent until the budget is spent or the test rate stops it, then save ``final``.

        A tuner that does not learn is not trained. An agent with ``train_with(env, loop)`` drives its
        own loop over ``CountingEnv``; every other agent is stepped by ``tunekit.runs.loop.step_loop``.
        ``console``: where the progress bar goes (None: rich's default).
        """
        agent = self.built.agent
        if not agent.learns:
            return
        if not self.done:
            with TrainingProgress(self.total, self.unit, console=console) as bar:
                self.attach_progress(bar)
                if hasattr(agent, "train_with"):
                    try:
                        agent.train_with(CountingEnv(self.built.env, self), self)
                    except StopTraining:
                        pass
                else:
                    step_loop(self.built.env, agent, lambda: self.done, self.record)
                self._show_progress(force=True)
        self.checkpoint("final")

    def resume_from(self, path: Path, state: dict[str, Any]) -> None:
        """Continue from checkpoint ``state`` (read from ``path``): counters, tests, RNG, and
        ``metrics.jsonl`` cut back to the rows written when it was saved."""
        loaded(path, "training loop state", lambda: self.load_state_dict(state["loop"]))
        loaded(path, "random number generator state", lambda: load_rng_state(state["rng"]))
        counter = iter(range(self.metrics_rows))
        self.folder.truncate_metrics(lambda record: next(counter, None) is not None)

    # -- checkpoints --------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "env_steps": self.env_steps, "episodes": self.episodes,
            "metrics_rows": self.metrics_rows, "seconds": self.seconds, "tests": list(self.tests),
            "next_test_at": self.next_test_at, "next_checkpoint_at": self.next_checkpoint_at,
            "stopped_early": self.stopped_early,
            "loss_sums": {k: v.cpu() for k, v in self._loss_sums.items()}, "loss_count": self._loss_count,
            "stats": dict(self._stats),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env_steps, self.episodes = int(state["env_steps"]), int(state["episodes"])
        self.metrics_rows = int(state["metrics_rows"])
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

