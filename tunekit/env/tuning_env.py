"""The batched tuning environment: ``num_envs`` units of one filter model, stepped together.

Implements rsl-rl-lib's ``VecEnv`` contract, so ``OnPolicyRunner`` trains on it as is; the
gymnasium wrappers in ``tunekit.env.gym`` and the evaluation protocol run on the same core.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from tunekit.env import seeding
from tunekit.filters import bench
from tunekit.errors import TunekitError
from tunekit.settings import EnvSettings
from tunekit.filters.base import FilterModel, Sweep
from tunekit.filters.response import small_batch_numpy
from tunekit.observations.base import Observation
from tunekit.rewards.base import RewardTerm, Transition, passband_index, worst_return_loss_db

OBS_DTYPE = torch.float32  # what policies read, whatever the filter model computes in


class _MeasuredSweep(Sweep):
    """A sweep whose dB curve is computed once: observation, reward terms and spec all read it."""

    def s11_db(self) -> torch.Tensor:
        cached = self.__dict__.get("_s11_db")
        if cached is None:
            # 10 log10 |s|^2 equals base.db's 20 log10 |s| (same -300 dB floor) without the square root.
            s11 = self.s11
            if (small_batch_numpy(s11.shape[0], s11.device) and not s11.requires_grad and s11.is_contiguous()
                    and not s11.is_conj()):
                # the same bits: numpy squares, adds and clamps as torch does; the log10 stays torch's
                s = s11.numpy()
                power = s.real * s.real
                power += s.imag * s.imag
                cached = 10.0 * torch.log10(torch.from_numpy(np.maximum(power, 1e-30, out=power)))
            else:
                power = s11.real.square() + s11.imag.square()
                cached = 10.0 * torch.log10(power.clamp_min(1e-30))
            self.__dict__["_s11_db"] = cached
        return cached

    @classmethod
    def of(cls, sweep: Sweep) -> "_MeasuredSweep":
        return sweep if isinstance(sweep, cls) else cls(sweep.frequencies_mhz, sweep.s11, sweep.s21, sweep.s22)

    def __getitem__(self, index) -> "_MeasuredSweep":
        pick = lambda t: None if t is None else t[index]
        out = _MeasuredSweep(self.frequencies_mhz, self.s11[index], pick(self.s21), pick(self.s22))
        out.__dict__["_s11_db"] = self.s11_db()[index]
        return out

    def with_rows(self, index: torch.Tensor, rows: "_MeasuredSweep") -> "_MeasuredSweep":
        """A copy with the rows at ``index`` replaced (out of place: the caller may hold this sweep)."""
        put = lambda a, b: None if a is None else a.index_copy(0, index, b)
        out = _MeasuredSweep(self.frequencies_mhz, put(self.s11, rows.s11), put(self.s21, rows.s21), put(self.s22, rows.s22))
        out.__dict__["_s11_db"] = self.s11_db().index_copy(0, index, rows.s11_db())
        # what reward terms cached per row stays valid outside ``index`` (tunekit.rewards.base.cached_rows)
        out.__dict__["_row_cache"] = {
            key: (value, index if stale is None else torch.cat([stale, index]))
            for key, (value, stale) in self.__dict__.get("_row_cache", {}).items()
        }
        return out


class _Moved(NamedTuple):
    """What ``TuningEnv._advance`` computed for one move of every env (``(n,)`` unless noted)."""

    sweep: _MeasuredSweep
    worst: torch.Tensor
    margin: torch.Tensor
    reward: torch.Tensor  # the env's dtype
    terms: list[torch.Tensor]  # each reward term's weighted share, in ``rewards`` order
    success: torch.Tensor
    time_out: torch.Tensor
    done: torch.Tensor
    hits: torch.Tensor  # (n, m)
    hit_count: torch.Tensor
    invalid: torch.Tensor


def _same_device(a: torch.device, b: torch.device) -> bool:
    """``cuda`` names the current GPU, so it matches ``cuda:0`` there."""
    if a.type != b.type:
        return False
    if a.type == "cuda" and (a.index is None or b.index is None):
        current = torch.cuda.current_device()
        return (a.index if a.index is not None else current) == (b.index if b.index is not None else current)
    return a.index == b.index or a.index is None or b.index is None


class TuningEnv(VecEnv):
    """``num_envs`` units of one filter model, tuned by screw moves, batched on one device.

    Each step: ``z <- z + a * step_size`` for actions ``a`` in [-1, 1]^m; a screw whose move would
    leave its range stays put (a limit hit). One ``measure`` call sweeps all envs (plus one for the
    envs that reset, on steps where some do); the observation and every reward term are computed on
    the batch, and the sweep after a move is kept as the next move's sweep before. An episode ends on success (the spec holds:
    ``terminated``) or after ``max_steps`` moves (a time-out, reported in ``extras["time_outs"]``,
    not a failure state). Finished envs are reset in the same step (``auto_reset``) and the step
    returns their first observation; the observation that ended the episode is in
    ``extras["final_observation"]``.

    With bench effects on the filter model (``filter_model.bench_effects``, ``tunekit.filters.bench``) the env
    holds each env's bench state (``bench_state``: actual screw positions, their errors, the
    direction of each screw's last move, the drift), resets it with the episode, and every sweep it
    measures, judges and observes is the bench's: ``self.screws`` stay the commanded positions.

    Random starts are uniform over each screw's range and depend only on ``(seed, env id,
    episode number)`` (``tunekit.env.seeding``): env ``i`` of a batch and a single env with
    ``first_env_id = i`` see the same starts, and so does every agent evaluated on the same seed.
    Each env tunes the unit ``unit_seed``, or, with ``randomize_units``, a new unit per episode
    drawn from the same counters (seeds >= 2**30; held-out units lie below,
    ``tunekit.env.seeding.held_out_unit_seeds``), or the units of ``unit_seeds``.

    Observation groups (TensorDict, batch ``(num_envs,)``, float32):
        ``policy``: ``(n, observation.dim)`` the features; ``s11_db``: ``(n, P)`` the measured
        curve; ``margin_db``: ``(n,)`` how far the
        unit is inside its spec (>= 0 passes); ``screw_moves``: ``(n, m)`` screws relative to the
        episode start (all a robot knows of its screws); ``s11``, ``s21``, ``s22``: ``(n, P, 2)`` the
        complex sweep as real and imaginary parts (S21/S22 when the model measures them). Classical tuners use the measured groups.

    Extras of ``step``:
        ``time_outs``, ``terminated``: ``(n,)`` bool, why an episode ended;
        ``limit_hits``: ``(n, m)`` bool, the screws whose move was refused this step;
        ``final_observation``: the observation before any reset (equal to the returned one for envs
        that did not finish);
        ``log``: ``{"step/reward/<name>": weighted mean of the term, "step/env/...": rates}``, 0-d tensors (the
        TensorBoard tags of a PPO run);
        ``episode``: one entry per episode that ended this step, ``(k,)`` tensors ``steps, success,
        return, limit_hits, invalid_actions, worst_return_loss_db, margin_db`` and ``reward/<name>``
        (the term's episode sum), for the envs ``extras["episode_env_ids"]`` ``(k,)``; empty of them
        when no episode ended. It also repeats the ``log`` entries: rsl-rl's logger reads
        ``extras["episode"]`` in place of ``extras["log"]``, averaging each key over the step's
        finished episodes (shown as ``Episode/<key>``).

    Invalid actions (NaN, inf, or outside [-1, 1]) follow ``invalid_actions``: ``clip`` replaces
    NaN by 0 and clips to [-1, 1], counting each such entry (``invalid_actions`` in the episode
    info, ``step/env/invalid_actions`` in the log); ``reject`` raises ``TunekitError``.

    Args:
        filter_model: the filter type; its device and dtype are the env's.
        observation: what the policy sees; set up (fitted) here unless it was loaded.
        rewards: ``{name: (weight, term)}``; the reward is the weighted sum of the terms.
        settings: the ``[env]`` settings (an ``EnvSettings`` or a dict of its fields).
        seed: seed of the random starts (and of random units).
        device: must match the filter model's device when given.
        auto_reset: reset finished envs inside ``step``; when false a finished env stays frozen
            (actions ignored, reward 0) until ``reset`` (gymnasium single env, evaluation).
        first_env_id: id of the first env for seeding (env ``i`` has id ``first_env_id + i``).
        unit_seeds: ``(num_envs,)`` fixed unit seed per env, instead of ``unit_seed`` or the default
            draw over units (an explicit ``randomize_units = true`` with them is an error).
        success_margin_db: the spec margin at which an episode counts as tuned and ends, dB (0: the
            spec itself; ``tunekit apply`` asks for a guard band above it).
    """

    def __init__(
        self,
        filter_model: FilterModel,
        observation: Observation,
        rewards: Mapping[str, tuple[float, RewardTerm]],
        settings: EnvSettings | Mapping[str, Any] | None = None,
        *,
        seed: int = 0,
        device: str | torch.device | None = None,
        auto_reset: bool = True,
        first_env_id: int = 0,
        unit_seeds: torch.Tensor | list[int] | None = None,
        success_margin_db: float = 0.0,
    ):
        if settings is None:
            settings = EnvSettings()
        elif not isinstance(settings, EnvSettings):
            settings = EnvSettings(**dict(settings))
        if unit_seeds is not None and settings.randomize_units and "randomize_units" not in settings.model_fields_set:
            settings = settings.model_copy(update={"randomize_units": False})  # named units replace the default draw
        self.settings = settings
        self.filter = filter_model
        self.device = torch.device(filter_model.device)
        if device is not None and not _same_device(torch.device(device), self.device):
            raise TunekitError(
                f"env device {str(device)!r} differs from the filter model's device {str(self.device)!r}; "
                "build the filter model on the device the env should run on"
            )
        self.dtype = filter_model.dtype
        self.spec = filter_model.spec
        self.num_envs = settings.num_envs
        self.num_actions = filter_model.num_screws
        self.max_episode_length = settings.max_steps
        self.step_size = settings.step_size
        self.invalid_actions = settings.invalid_actions
        self.auto_reset = auto_reset
        self.success_margin_db = float(success_margin_db)
        self.seed = int(seed)
        self.first_env_id = int(first_env_id)
        self.observation = observation
        self.rewards = dict(rewards)
        self.cfg = {"env": settings.model_dump(), "seed": self.seed, "filter": type(filter_model).__name__,
                    "observation": type(observation).__name__,
                    "rewards": {name: {"weight": w, "term": type(t).__name__} for name, (w, t) in self.rewards.items()}}

        n, m, dev, dtype = self.num_envs, self.num_actions, self.device, self.dtype
        self.screw_low = filter_model.screw_low.to(dev, dtype)
        self.screw_high = filter_model.screw_high.to(dev, dtype)
        if dev.type == "cpu":
            self._screw_low_numpy, self._screw_high_numpy = self.screw_low.numpy(), self.screw_high.numpy()
        self.env_ids = self.first_env_id + torch.arange(n, device=dev, dtype=torch.int64)
        self.episode_count = torch.zeros(n, device=dev, dtype=torch.int64)
        self._passband_index = passband_index(self.spec, filter_model.frequencies_mhz.to(dev))
        self._passband_numpy = self._passband_index.cpu().numpy()
        self._fast_margin = self.spec.insertion_loss_db is None and not self.spec.rejection

        if unit_seeds is not None:
            if settings.randomize_units:
                raise TunekitError("env: unit_seeds fixes each env's unit, so it cannot be combined with env.randomize_units")
            self.unit_seeds = torch.as_tensor(unit_seeds, dtype=torch.int64, device=dev).reshape(-1)
            if self.unit_seeds.numel() != n:
                raise TunekitError(f"env: unit_seeds has {self.unit_seeds.numel()} seeds for {n} envs")
        else:
            self.unit_seeds = torch.full((n,), settings.unit_seed, device=dev, dtype=torch.int64)
        if settings.randomize_units:
            self.unit_seeds = self._draw_unit_seeds(self.env_ids, self.episode_count)
        self.units = filter_model.units(self.unit_seeds)

        for name, (weight, term) in self.rewards.items():
            if not isinstance(term, RewardTerm):
                raise TunekitError(f"reward.{name}: {type(term).__name__} is not a tunekit.rewards.RewardTerm")
            if not isinstance(weight, int | float) or isinstance(weight, bool) or not math.isfinite(weight):
                raise TunekitError(f"reward.{name}.weight = {weight!r}: must be a finite number")
            term.key = f"reward.{name}"
            term.setup(filter_model)
        generator = torch.Generator(device=dev).manual_seed(self.seed)
        fit_units = self.units
        if settings.randomize_units:  # fit on many units, not only the first batch
            ids = torch.arange(256, device=dev, dtype=torch.int64) - 1_000_000
            fit_units = filter_model.units(self._draw_unit_seeds(ids, torch.zeros_like(ids)))
        observation.setup(filter_model, fit_units, generator)

        self.screws = torch.zeros(n, m, device=dev, dtype=dtype)
        self.start_screws = torch.zeros_like(self.screws)
        self.episode_length_buf = torch.zeros(n, device=dev, dtype=torch.long)
        self.episode_steps = torch.zeros(n, device=dev, dtype=torch.long)  # moves made (rsl-rl may offset the buffer)
        self.finished = torch.zeros(n, device=dev, dtype=torch.bool)
        self.succeeded = torch.zeros(n, device=dev, dtype=torch.bool)
        self.episode_return = torch.zeros(n, device=dev, dtype=dtype)
        self.episode_terms = torch.zeros(n, len(self.rewards), device=dev, dtype=dtype)
        self.episode_limit_hits = torch.zeros(n, device=dev, dtype=torch.long)
        self.episode_invalid_actions = torch.zeros(n, device=dev, dtype=torch.long)
        self._sweep: _MeasuredSweep | None = None
        # What a bench adds (tunekit.filters.bench): the model declares it, the env holds the state.
        effects = getattr(filter_model, "bench_effects", None)
        self.bench = effects if effects is not None and effects.enabled else None
        self.bench_state: TensorDict | None = None
        self.reset()

    # -- starts and units ------------------------------------------------------------------------
    def _draw_unit_seeds(self, env_ids: torch.Tensor, episodes: torch.Tensor) -> torch.Tensor:
        return seeding.training_unit_seeds(seeding.episode_keys(self.seed, env_ids, episodes, seeding.STREAM_UNIT))

    def _draw_starts(self, env_ids: torch.Tensor, episodes: torch.Tensor) -> torch.Tensor:
        keys = seeding.episode_keys(self.seed, env_ids, episodes, seeding.STREAM_START)
        u = seeding.uniform(keys, self.num_actions, self.dtype)
        return self.screw_low + (self.screw_high - self.screw_low) * u

    def _bench_keys(self, index: torch.Tensor | None, measurements: torch.Tensor) -> torch.Tensor:
        ids, episodes = (self.env_ids, self.episode_count) if index is None else (self.env_ids[index], self.episode_count[index])
        return seeding.measurement_keys(self.seed, ids, episodes, measurements)

    def _measure(
        self, screws: torch.Tensor, units: TensorDict, index: torch.Tensor | None = None,
        state: TensorDict | None = None,
    ) -> tuple[_MeasuredSweep, torch.Tensor, torch.Tensor]:
        """Sweep, ``(n,)`` worst in-band return loss and ``(n,)`` spec margin, one ``measure`` call.

        With bench effects the sweep is the measured one (``tunekit.filters.bench``) of the envs
        ``index`` (all when None): screws act at their electrical positions (those of the bench
        ``state``, default the env's own, which follow ``screws`` through ``bench.advance``), the
        trace is drifted, phase loaded and noisy, and success is judged on it.
        """
        if self.bench is None:
            raw = self.filter.measure(screws, units)
        else:
            if state is None:
                state = self.bench_state if index is None else self.bench_state[index]
            raw = self.filter.measure(bench.electrical_positions(state, self.bench), units)
            raw = bench.measured_sweep(raw, state, self.bench, self._bench_keys(index, state["measurements"]))
        sweep = _MeasuredSweep.of(raw)
        s11_db = sweep.s11_db()
        if self._fast_margin and small_batch_numpy(s11_db.shape[0], s11_db.device) and not s11_db.requires_grad:
            worst_np = -s11_db.numpy()[:, self._passband_numpy].max(axis=1)  # worst_return_loss_db, in numpy
            return sweep, torch.from_numpy(worst_np), torch.from_numpy(worst_np - self.spec.return_loss_db)
        worst = worst_return_loss_db(s11_db, self._passband_index)
        margin = worst - self.spec.return_loss_db if self._fast_margin else self.spec.margin_db(sweep)
        return sweep, worst, margin

    def _reset_rows(self, index: torch.Tensor) -> None:
        ids, episodes = self.env_ids[index], self.episode_count[index]
        starts = self._draw_starts(ids, episodes)
        if self.settings.randomize_units:
            seeds = self._draw_unit_seeds(ids, episodes)
            self.unit_seeds = self.unit_seeds.index_copy(0, index, seeds)
            self.units[index] = self.filter.units(seeds)
        self.episode_count = self.episode_count.index_add(0, index, torch.ones_like(index))
        self.screws = self.screws.index_copy(0, index, starts)
        self.start_screws = self.start_screws.index_copy(0, index, starts)
        if self.bench is not None:
            fresh = bench.initial_state(starts)
            if self.bench_state is None or index.numel() == self.num_envs:
                self.bench_state = fresh
            else:
                self.bench_state = self.bench_state.clone()
                self.bench_state[index] = fresh
        sweep, worst, margin = self._measure(starts, self.units[index], index)
        if self._sweep is None or index.numel() == self.num_envs:
            self._sweep, self._worst, self._margin = sweep, worst, margin
        else:
            self._sweep = self._sweep.with_rows(index, sweep)
            self._worst = self._worst.index_copy(0, index, worst)
            self._margin = self._margin.index_copy(0, index, margin)
        for buf in ("episode_length_buf", "episode_steps", "episode_limit_hits", "episode_invalid_actions", "episode_return", "episode_terms"):
            setattr(self, buf, getattr(self, buf).index_fill(0, index, 0))
        self.finished = self.finished.index_fill(0, index, False)
        self.succeeded = self.succeeded.index_fill(0, index, False)

    def _hold_finished(
        self, active: torch.Tensor, before: TensorDict, sweep: _MeasuredSweep, worst: torch.Tensor, margin: torch.Tensor
    ):
        """A frozen env's bench stands still: its last measurement (noise, drift) stays its result."""
        held = (~active).nonzero().squeeze(1)
        if held.numel() == 0:
            return sweep, worst, margin
        state = self.bench_state.clone()
        state[held] = before[held]
        self.bench_state = state
        return (sweep.with_rows(held, self._sweep[held]), worst.index_copy(0, held, self._worst[held]),
                margin.index_copy(0, held, self._margin[held]))

    # -- observations ---------------------------------------------------------------------------
    def _observe(self, sweep: Sweep, margin: torch.Tensor, moves: torch.Tensor) -> TensorDict:
        groups = {
            "policy": self.observation(sweep, moves).to(OBS_DTYPE),
            "s11_db": sweep.s11_db().to(OBS_DTYPE),
            "margin_db": margin.to(OBS_DTYPE),
            "screw_moves": moves.to(OBS_DTYPE),
            # the complex sweep as (re, im), for tuners that extract a model from it (tunekit.agents.model_tuner)
            "s11": torch.view_as_real(sweep.s11).to(OBS_DTYPE),
        }
        for name in ("s21", "s22"):
            if getattr(sweep, name) is not None:
                groups[name] = torch.view_as_real(getattr(sweep, name)).to(OBS_DTYPE)
        return TensorDict(groups, batch_size=[sweep.num_units], device=self.device)

    def get_observations(self) -> TensorDict:
        if self._obs is None:  # after ``_step_lean``: built on demand
            self._obs = self._observe(*self._obs_pending)
        return self._obs

    # -- VecEnv ---------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[TensorDict, dict]:
        """Start a new episode in every env; ``seed`` restarts the episode counters under a new seed."""
        if seed is not None:
            self.seed = int(seed)
            self.episode_count = torch.zeros_like(self.episode_count)
        self._reset_rows(torch.arange(self.num_envs, device=self.device))
        self._obs = self._observe(self._sweep, self._margin, self.screws - self.start_screws)
        return self._obs, {}

    def _valid_actions(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        actions = torch.as_tensor(actions)
        if tuple(actions.shape) != (self.num_envs, self.num_actions):
            raise TunekitError(
                f"actions have shape {tuple(actions.shape)}; this env takes ({self.num_envs}, {self.num_actions}) "
                "(num_envs, num_screws), each in [-1, 1]"
            )
        a = actions.to(self.device, self.dtype)
        bad = ~((a >= -1.0) & (a <= 1.0))  # NaN compares false
        if self.invalid_actions == "reject":
            if bool(bad.any()):
                env, screw = (int(v) for v in bad.nonzero()[0])
                raise TunekitError(
                    f"env.invalid_actions = 'reject': action of env {env}, screw {screw} is {float(a[env, screw])}; "
                    "actions must be finite and in [-1, 1] (set env.invalid_actions = 'clip' to clip them instead)"
                )
            return a, torch.zeros(self.num_envs, device=self.device, dtype=torch.long)
        a = torch.nan_to_num(a, nan=0.0).clamp(-1.0, 1.0)
        return a, bad.sum(dim=1)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Move the screws of every env by ``actions * step_size``.

        Args:
            actions: ``(num_envs, num_screws)`` in [-1, 1].

        Returns:
            observations (TensorDict), rewards ``(n,)``, dones ``(n,)`` bool, extras (see the class).
        """
        moved = self._advance(actions)
        sweep, margin, success, hit_count, invalid = moved.sweep, moved.margin, moved.success, moved.hit_count, moved.invalid
        obs = self._observe(sweep, margin, self.screws - self.start_screws)
        log: dict[str, torch.Tensor] = {f"step/reward/{name}": r.mean() for name, r in zip(self.rewards, moved.terms)}
        log["step/env/success"] = success.to(OBS_DTYPE).mean()
        log["step/env/limit_hits"] = hit_count.to(OBS_DTYPE).mean()
        log["step/env/invalid_actions"] = invalid.to(OBS_DTYPE).mean()
        log["step/env/worst_return_loss_db"] = moved.worst.to(OBS_DTYPE).mean()
        index = moved.done.nonzero().squeeze(1)  # the step's one host sync
        episode: dict[str, torch.Tensor] = {}
        if index.numel() > 0:
            episode = {key: value.index_select(0, index) for key, value in self.episode_stats().items()}
        extras = {
            "time_outs": moved.time_out, "terminated": success, "limit_hits": moved.hits,
            "final_observation": obs, "log": log, "episode": {**episode, **log}, "episode_env_ids": index,
        }

        if self.auto_reset:
            if index.numel() > 0:
                self._reset_rows(index)
                obs = obs.clone()
                obs[index] = self._observe(
                    self._sweep[index], self._margin[index], torch.zeros_like(self.screws[index])
                )
        else:
            self.finished = self.finished | moved.done
        self._obs = obs
        return obs, moved.reward.to(OBS_DTYPE), moved.done, extras

    def _advance(self, actions: torch.Tensor) -> "_Moved":
        """The move of ``step``: the screws, the sweep, the reward terms and the episode counters.

        ``step`` builds its observation, log and extras (and the auto-resets) from what this returns;
        ``tunekit.env.gym.TuningGymEnv`` reads only the few it returns itself (``_step_lean``).
        """
        if self.bench is None and small_batch_numpy(self.num_envs, self.device):
            return self._advance_numpy(actions)
        a, invalid = self._valid_actions(actions)
        active = ~self.finished
        if not self.auto_reset:
            a = a * active[:, None]
            invalid = invalid * active
        z = self.screws
        proposed = z + a * self.step_size
        hits = (proposed < self.screw_low) | (proposed > self.screw_high)
        z_new = torch.where(hits, z, proposed)
        if self.bench is not None:
            keys = self._bench_keys(None, self.bench_state["measurements"] + 1)
            bench_before = self.bench_state
            self.bench_state = bench.advance(bench_before, z, z_new, self.bench, keys)
        sweep, worst, margin = self._measure(z_new, self.units)
        if self.bench is not None and not self.auto_reset:
            sweep, worst, margin = self._hold_finished(active, bench_before, sweep, worst, margin)
        success = margin >= self.success_margin_db
        transition = Transition(
            before=self._sweep, after=sweep, spec=self.spec, screws_before=z, screws_after=z_new,
            limit_hits=hits, success=success, actions=a, passband_index=self._passband_index,
            worst_return_loss_before_db=self._worst, worst_return_loss_after_db=worst,
        )
        reward = torch.zeros(self.num_envs, device=self.device, dtype=self.dtype)
        terms = []
        for name, (weight, term) in self.rewards.items():
            r = weight * term(transition)
            if not self.auto_reset:
                r = r * active
            terms.append(r)
            reward = reward + r
        if not self.auto_reset:
            success = success & active
            hits = hits & active[:, None]
            reward = reward * active
        self.episode_length_buf = self.episode_length_buf + active
        self.episode_steps = self.episode_steps + active
        time_out = (self.episode_length_buf >= self.max_episode_length) & ~success & active
        done = success | time_out
        hit_count = hits.sum(dim=1)
        self.episode_return = self.episode_return + reward
        if terms:
            self.episode_terms = self.episode_terms + torch.stack(terms, dim=1)
        self.episode_limit_hits = self.episode_limit_hits + hit_count
        self.episode_invalid_actions = self.episode_invalid_actions + invalid
        self.succeeded = self.succeeded | success
        self.screws, self._sweep, self._worst, self._margin = z_new, sweep, worst, margin
        return _Moved(sweep, worst, margin, reward, terms, success, time_out, done, hits, hit_count, invalid)

    def _advance_numpy(self, actions: torch.Tensor) -> "_Moved":
        """``_advance`` for a few CPU envs without a bench, its bookkeeping in numpy on the state
        tensors' memory (``tunekit.filters.response.small_batch_numpy``: a single-env step is made of
        per-operation overheads). The same operations in the same order and dtypes, so the same
        bits: + - * and comparisons round alike in numpy and torch, a Python scalar meets the arrays
        in their dtype in both, and the reward terms still see torch tensors (views of these arrays).
        """
        actions = torch.as_tensor(actions)
        if tuple(actions.shape) != (self.num_envs, self.num_actions):
            self._valid_actions(actions)  # raises, naming the shapes
        a = actions.detach().to(self.device, self.dtype).numpy()
        bad = ~((a >= -1.0) & (a <= 1.0))  # NaN compares false
        if self.invalid_actions == "reject":
            if bad.any():
                self._valid_actions(actions)  # raises, naming the first bad entry
            invalid = np.zeros(self.num_envs, dtype=np.int64)
        else:
            if bad.any():  # else every entry is in [-1, 1] already, and nan_to_num and clamp keep it
                a = np.nan_to_num(a, nan=0.0)
                a = np.minimum(np.maximum(a, -1.0, out=a), 1.0, out=a)
            invalid = bad.sum(axis=1)
        active = ~self.finished.numpy()
        if not self.auto_reset:
            a = a * active[:, None]
            invalid = invalid * active
        z = self.screws.numpy()
        proposed = z + a * self.step_size
        hits = (proposed < self._screw_low_numpy) | (proposed > self._screw_high_numpy)
        z_new = np.where(hits, z, proposed)
        z_t, z_new_t = self.screws, torch.from_numpy(z_new)
        sweep, worst, margin = self._measure(z_new_t, self.units)
        success = margin.numpy() >= self.success_margin_db
        transition = Transition(
            before=self._sweep, after=sweep, spec=self.spec, screws_before=z_t, screws_after=z_new_t,
            limit_hits=torch.from_numpy(hits), success=torch.from_numpy(success), actions=torch.from_numpy(a),
            passband_index=self._passband_index, worst_return_loss_before_db=self._worst, worst_return_loss_after_db=worst,
        )
        reward = np.zeros(self.num_envs, dtype=z.dtype)
        terms = []
        for name, (weight, term) in self.rewards.items():
            r = term(transition)
            if r.dtype == z_t.dtype and r.device.type == "cpu" and not r.requires_grad:
                r = weight * r.numpy()
            else:  # an unusual term: its weighting as torch does it
                r = (weight * r).detach().cpu().numpy()
            if not self.auto_reset:
                r = r * active
            terms.append(r)
            reward = reward + r
        if not self.auto_reset:
            success = success & active
            hits = hits & active[:, None]
            reward = reward * active
        length = self.episode_length_buf.numpy() + active
        self.episode_length_buf = torch.from_numpy(length)
        self.episode_steps = torch.from_numpy(self.episode_steps.numpy() + active)
        time_out = (length >= self.max_episode_length) & ~success & active
        done = success | time_out
        hit_count = hits.sum(axis=1)
        self.episode_return = torch.from_numpy(self.episode_return.numpy() + reward)
        if terms:
            self.episode_terms = torch.from_numpy(self.episode_terms.numpy() + np.stack(terms, axis=1))
        self.episode_limit_hits = torch.from_numpy(self.episode_limit_hits.numpy() + hit_count)
        self.episode_invalid_actions = torch.from_numpy(self.episode_invalid_actions.numpy() + invalid)
        self.succeeded = torch.from_numpy(self.succeeded.numpy() | success)
        self.screws, self._sweep, self._worst, self._margin = z_new_t, sweep, worst, margin
        as_torch = torch.from_numpy
        return _Moved(sweep, worst, margin, as_torch(reward), [as_torch(r) for r in terms], as_torch(success),
                      as_torch(time_out), as_torch(done), as_torch(hits), as_torch(hit_count), as_torch(invalid))

    def _step_lean(self, actions: torch.Tensor) -> tuple[torch.Tensor, "_Moved"]:
        """``step`` for a caller that needs only the policy features and ``_advance``'s results
        (the gymnasium single env, ``auto_reset = False``): no log, no episode statistics, and the
        observation groups (``get_observations``) built only when asked for."""
        if self.auto_reset:
            raise RuntimeError("_step_lean needs auto_reset = False (it resets nothing)")
        moved = self._advance(actions)
        self.finished = self.finished | moved.done
        moves = self.screws - self.start_screws
        self._obs = None
        self._obs_pending = (moved.sweep, moved.margin, moves)
        return self.observation(moved.sweep, moves).to(OBS_DTYPE), moved

    def episode_stats(self) -> dict[str, torch.Tensor]:
        """Per-env ``(n,)`` statistics of the current (or just finished) episode."""
        stats = {
            "steps": self.episode_steps.clone(),
            "success": self.succeeded.clone(),
            "return": self.episode_return.clone(),
            "limit_hits": self.episode_limit_hits.clone(),
            "invalid_actions": self.episode_invalid_actions.clone(),
            "worst_return_loss_db": self._worst.clone(),
            "margin_db": self._margin.clone(),
        }
        for k, name in enumerate(self.rewards):
            stats[f"reward/{name}"] = self.episode_terms[:, k].clone()
        return stats

    # -- references -----------------------------------------------------------------------------
    def tuned_screws(self) -> torch.Tensor | None:
        """``(n, m)`` each env's unit's tuned screw positions, or None when the model does not know them."""
        return self.filter.tuned_screws(self.units)

    def steps_to_zstar(self) -> torch.Tensor | None:
        """``(n,)`` int64 full-step moves from the current starts to the tuned screws exactly:
        ``ceil(max_k |z_k - z*_k| / step_size)``; None when the model does not know ``z*``."""
        tuned = self.tuned_screws()
        if tuned is None:
            return None
        distance = (self.start_screws - tuned.to(self.start_screws)).abs().amax(dim=1) / self.step_size
        return torch.ceil(distance - 1e-6).clamp_min(0).to(torch.int64)

    @torch.no_grad()
    def oracle_action(self) -> torch.Tensor | None:
        """``(n, m)`` the z*-aware oracle's next move from the current screws, in action units.

        Every screw toward its unit's tuned position ``z*`` by at most one ``step_size``:
        ``clamp((z* - z) / step_size, -1, 1)``, the move ``oracle_steps`` makes. A privileged
        teacher for learners trained in simulation (``tunekit.agents.dagger``); it is never part of
        an observation. None when the model does not know ``z*`` (measured data, a bench).
        """
        tuned = self.tuned_screws()
        if tuned is None:
            return None
        return ((tuned.to(self.screws) - self.screws) / self.step_size).clamp(-1.0, 1.0)

    @torch.no_grad()
    def oracle_steps(self) -> torch.Tensor | None:
        """``(n,)`` int64 moves of the z*-aware straight-line tuner from the current starts.

        The oracle knows each unit's tuned screws ``z*``: every step it moves every screw toward
        ``z*`` by at most ``step_size`` and it stops at the first state where the spec holds (0 when
        the start passes). It reaches ``z*`` after ``steps_to_zstar`` moves at the latest; a unit
        whose ``z*`` fails the spec counts ``steps_to_zstar``. One batched sweep per step, at most
        ``max(steps_to_zstar)`` sweeps. None when the model does not know ``z*``.

        On a bench the oracle tunes that bench: its screws go through their own bench state from
        the start (backlash, hysteresis, positioning error, drift) and it is judged on the measured
        sweep, with the noise of the measurement keys the episode's own moves draw.
        """
        tuned = self.tuned_screws()
        if tuned is None:
            return None
        tuned = tuned.to(self.start_screws)
        limit = self.steps_to_zstar()
        z = self.start_screws.clone()
        state = None if self.bench is None else bench.initial_state(z)
        _, _, margin = self._measure(z, self.units, state=state)
        steps = torch.where(margin >= 0, torch.zeros_like(limit), limit)
        open_ = margin < 0
        for t in range(1, int(limit.max()) + 1 if limit.numel() else 1):
            z_new = z + (tuned - z).clamp(-self.step_size, self.step_size)
            if state is not None:
                state = bench.advance(state, z, z_new, self.bench, self._bench_keys(None, state["measurements"] + 1))
            z = z_new
            _, _, margin = self._measure(z, self.units, state=state)
            passed = open_ & (margin >= 0)
            steps = torch.where(passed, torch.full_like(steps, t), steps)
            open_ = open_ & ~passed
            if t % 8 == 0 and not bool(open_.any()):
                break
        return steps

    _STATE_TENSORS = (
        "screws", "start_screws", "episode_length_buf", "episode_steps", "finished", "succeeded", "episode_return",
        "episode_terms", "episode_limit_hits", "episode_invalid_actions", "episode_count", "unit_seeds",
        "_worst", "_margin",
    )

    def state_dict(self) -> dict[str, Any]:
        """The mutable state (CPU tensors), so a resumed run continues bit for bit."""
        sweep = self._sweep
        return {
            **{name: getattr(self, name).detach().cpu().clone() for name in self._STATE_TENSORS},
            "sweep": {k: None if v is None else v.detach().cpu().clone()
                      for k, v in (("s11", sweep.s11), ("s21", sweep.s21), ("s22", sweep.s22), ("s11_db", sweep.s11_db()))},
            "obs": self.get_observations().cpu().clone(),
            "seed": self.seed,
            "bench": None if self.bench_state is None else self.bench_state.cpu().clone().to_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned, into an env built the same way (same batch and model)."""
        for name in self._STATE_TENSORS:
            current = getattr(self, name)
            saved = state[name] if name in state or name != "episode_steps" else state["episode_length_buf"]
            if tuple(saved.shape) != tuple(current.shape):
                raise TunekitError(f"env state {name!r} has shape {tuple(saved.shape)}, this env {tuple(current.shape)}")
            setattr(self, name, saved.to(current.device, current.dtype))
        self.units = self.filter.units(self.unit_seeds)
        s = {k: None if v is None else v.to(self.device) for k, v in state["sweep"].items()}
        sweep = _MeasuredSweep(self._sweep.frequencies_mhz, s["s11"], s["s21"], s["s22"])
        sweep.__dict__["_s11_db"] = s["s11_db"]
        self._sweep = sweep
        self._obs = state["obs"].to(self.device)
        self.seed = int(state["seed"])
        if self.bench is not None:
            if state.get("bench") is None:
                raise TunekitError("env state has no bench state, but this env's filter has bench effects; "
                                   "resume it with the filter it was saved with")
            saved = state["bench"]
            self.bench_state = TensorDict(
                {k: v.to(self.device, self.bench_state[k].dtype) for k, v in saved.items()},
                batch_size=[self.num_envs], device=self.device,
            )

    def spawn(self, **changes: Any) -> "TuningEnv":
        """A new env on the same filter model, observation (keeping its fit) and reward terms.

        ``changes`` are ``EnvSettings`` fields and constructor keywords (``seed``, ``auto_reset``,
        ``first_env_id``, ``unit_seeds``, ``success_margin_db``); the rest is copied from this env.
        """
        fields = set(EnvSettings.model_fields)
        settings = self.settings.model_copy(update={k: v for k, v in changes.items() if k in fields})
        kwargs = {"seed": self.seed, "auto_reset": self.auto_reset, "first_env_id": 0, "unit_seeds": None,
                  "success_margin_db": self.success_margin_db}
        unknown = set(changes) - fields - set(kwargs)
        if unknown:
            raise TypeError(f"spawn() got unknown changes {sorted(unknown)}")
        kwargs.update({k: v for k, v in changes.items() if k not in fields})
        return TuningEnv(self.filter, self.observation, self.rewards, EnvSettings(**settings.model_dump()), **kwargs)

    def close(self) -> None:
        """Nothing to release (kept for gymnasium-style callers)."""
