"""Gymnasium faces of the tuning env: a single ``gymnasium.Env`` and a ``gymnasium.vector.VectorEnv``.

Both run on ``TuningEnv`` (numpy float32 at the boundary), so a gymnasium-speaking library
(stable-baselines3, CleanRL scripts, ...) trains on tunekit filters. Importing ``tunekit.env``
registers one id per coupling-matrix preset, ``tunekit/CouplingMatrix-<preset>-v0`` (and
``tunekit/CouplingMatrix-v0`` = ``paper-4``), each with ``max_episode_steps`` = the ``[env]``
default ``max_steps``::

    import gymnasium as gym
    import tunekit.env  # noqa: F401  (registers tunekit/* ids)

    env = gym.make("tunekit/CouplingMatrix-easy-2-v0", step_size=0.5)
    vec = gym.make_vec("tunekit/CouplingMatrix-easy-2-v0", num_envs=64, vectorization_mode="vector_entry_point")

Keyword arguments (``GYM_KWARGS`` lists them; a misspelt one is a ``TunekitError`` with a
suggestion): the ``[env]`` settings ``max_steps``, ``step_size``, ``unit_seed``,
``randomize_units``, ``invalid_actions``; ``seed``, ``device``; ``filter`` / ``filter_params``
(``preset`` a shortcut), ``observation`` / ``observation_params``, ``rewards`` (recipe-style tables,
default the paper's goal + limit + 10 * direction); ``num_envs`` for ``gym.make_vec`` (``gym.make``
accepts 1 and names the ``make_vec`` call for more). To lengthen
episodes give ``max_steps=N`` and, for ``gym.make``, ``max_episode_steps=N`` (gymnasium's own
time limit, which ``gym.make`` applies on top).

With at most ``tunekit.filters.response.SMALL_BATCH_STATES`` (32) units on the CPU, both step their
physics through the numpy twin of the fast response path (``small_batches``), which agrees with the
batched torch path of ``TuningEnv`` to float tolerance; ``tunekit run`` keeps the torch path, so
seeded runs keep their bits. Inside the same block the env's books (``TuningEnv._advance_numpy``),
the dB curve and the goal, limit and direction rewards run numpy twins that give the torch code's
bits exactly, and ``TuningGymEnv.step`` skips what it does not return (the rsl-rl log, episode
statistics, the other observation groups: ``TuningEnv._step_lean``): a single-env step is made of
per-operation overheads (``benchmarks/bench_speed.py --only gym`` shows where its time goes).

Observation: the ``policy`` features (``Box(-inf, inf, (dim,), float32)``); action:
``Box(-1, 1, (m,), float32)``. The measured curve and spec margin are in ``info``
(``s11_db``, ``margin_db``), with the step's ``limit_hits`` and the episode's ``episode_steps`` and
``episode_invalid_actions`` (entries clipped so far).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pydantic
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from tunekit.env.build import build_env
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError, closest
from tunekit.filters.presets import PRESETS
from tunekit.filters.response import SMALL_BATCH_STATES, small_batches
from tunekit.settings import EnvSettings


def _env_ids() -> dict[str, dict[str, Any]]:
    # The paper's MDP on the coupling-matrix simulator: 20 PCA features, goal + limit + 10 * direction.
    ids = {"tunekit/CouplingMatrix-v0": {"filter": "coupling-matrix", "preset": "paper-4"}}
    ids.update({f"tunekit/CouplingMatrix-{name}-v0": {"filter": "coupling-matrix", "preset": name} for name in PRESETS})
    return ids


ENV_IDS = _env_ids()

BUILD_KWARGS = ("filter", "filter_params", "preset", "observation", "observation_params", "observation_state",
                "rewards", "settings", "seed", "device", "first_env_id")
"""Keyword arguments of ``tunekit.env.build.build_env`` a gymnasium env takes (plus the ``[env]`` fields)."""


def gym_kwargs() -> list[str]:
    """Every keyword argument the ``tunekit/*`` gymnasium ids take."""
    return sorted({*BUILD_KWARGS, *EnvSettings.model_fields, "env", "render_mode", "max_episode_steps"})


def _check_kwargs(kwargs: dict[str, Any], num_envs_allowed: bool) -> None:
    allowed = set(gym_kwargs()) | ({"num_envs"} if num_envs_allowed else set())
    for name in kwargs:
        if name not in allowed:
            suggestion = closest(name, sorted(allowed))
            raise TunekitError(
                f"tunekit gymnasium env: unknown keyword argument {name!r}"
                + (f"; did you mean {suggestion!r}?" if suggestion else ";")
                + f" The keyword arguments are: {', '.join(sorted(allowed))}."
            )


def _numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float32).numpy()


def _core(env: TuningEnv | None, num_envs: int, auto_reset: bool, kwargs: dict[str, Any]) -> TuningEnv:
    if env is not None:
        if kwargs:
            raise TypeError(f"give either env or build arguments, not both (got {sorted(kwargs)})")
        if env.num_envs != num_envs or env.auto_reset != auto_reset:
            raise ValueError(f"env has num_envs={env.num_envs}, auto_reset={env.auto_reset}; need {num_envs}, {auto_reset}")
        return env
    if "max_episode_steps" in kwargs:  # gymnasium's name (make_vec passes the id's) for the env's own limit
        limit = kwargs.pop("max_episode_steps")
        kwargs.setdefault("max_steps", limit)
    try:
        return build_env(num_envs=num_envs, auto_reset=auto_reset, **kwargs)
    except pydantic.ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])} = {e.get('input')!r}: {e['msg']}" for e in exc.errors())
        raise TunekitError(f"tunekit gymnasium env: {problems} (the keyword arguments are [env] settings: "
                           "tunekit list or tunekit.env.gym.gym_kwargs())") from None


class TuningGymEnv(gymnasium.Env):
    """One filter unit as a ``gymnasium.Env``.

    ``reset(seed=s)`` restarts the episode counter under seed ``s``: episode k of this env starts
    where episode k of env ``first_env_id`` of a batched ``TuningEnv`` with seed ``s`` does.
    ``terminated`` is True when the spec is met, ``truncated`` at ``max_steps``.

    Args:
        env: a ``TuningEnv`` with ``num_envs = 1`` and ``auto_reset = False`` to wrap; or None to
            build one from ``build_kwargs`` (``tunekit.env.build.build_env``: ``preset``,
            ``observation``, ``rewards``, ``max_steps``, ``seed``, ...).
        render_mode: only None (there is nothing to render).
    """

    metadata = {"render_modes": []}

    def __init__(self, env: TuningEnv | None = None, render_mode: str | None = None, **build_kwargs: Any):
        _check_kwargs(build_kwargs, num_envs_allowed=False)
        self.core = _core(env, 1, False, build_kwargs)
        self.render_mode = render_mode
        m, dim = self.core.num_actions, self.core.observation.dim
        self.action_space = spaces.Box(-1.0, 1.0, (m,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self._started = False
        self._small = self.core.num_envs <= SMALL_BATCH_STATES  # the physics' numpy path (filters.response)
        # the lean step is TuningEnv.step less its log and extras; a subclass with its own step keeps it
        self._lean = type(self.core).step is TuningEnv.step

    def _info(self, obs) -> dict[str, Any]:
        return {"s11_db": _numpy(obs["s11_db"][0]), "margin_db": float(obs["margin_db"][0])}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None and not self._started:
            seed = self.core.seed  # the first episode is episode 0, as in the batched env
        self._started = True
        with small_batches(self._small):
            obs, _ = self.core.reset(seed=seed)
        return _numpy(obs["policy"][0]), self._info(obs)

    def step(self, action):
        a = torch.from_numpy(np.array(action, dtype=np.float32).reshape(1, -1))
        core = self.core
        if not self._lean:
            return self._step_full(a)
        # ``TuningEnv.step`` less what this env does not return (log, episode statistics, the other
        # observation groups): the same state, features, reward and flags (tests/env/test_gym_speed_path.py)
        with small_batches(self._small):
            policy, moved = core._step_lean(a)
        if policy.dtype != torch.float32 or moved.reward.dtype != torch.float32 or policy.device.type != "cpu":
            policy, reward = _numpy(policy), float(moved.reward.to(torch.float32)[0])
            s11_db, margin = _numpy(moved.sweep.s11_db()[0]).copy(), float(moved.margin.to(torch.float32)[0])
        else:
            reward, margin = float(moved.reward.numpy()[0]), float(moved.margin.to(torch.float32).numpy()[0])
            s11_db = moved.sweep.s11_db()[0].to(torch.float32).numpy().copy()
            policy = policy.numpy()
        info = {
            "s11_db": s11_db, "margin_db": margin, "limit_hits": int(moved.hit_count.cpu().numpy()[0]),
            "episode_invalid_actions": int(core.episode_invalid_actions.cpu().numpy()[0]),
            "episode_steps": int(core.episode_steps.cpu().numpy()[0]),
        }
        return policy[0], reward, bool(moved.success.cpu().numpy()[0]), bool(moved.time_out.cpu().numpy()[0]), info

    def _step_full(self, a: torch.Tensor):
        """``step`` through the wrapped env's own ``step`` (a ``TuningEnv`` subclass that overrides it)."""
        with small_batches(self._small):
            obs, reward, done, extras = self.core.step(a)
        info = self._info(obs)
        info["limit_hits"] = int(extras["limit_hits"][0].sum())
        info["episode_invalid_actions"] = int(self.core.episode_invalid_actions[0])
        info["episode_steps"] = int(self.core.episode_steps[0])
        return (_numpy(obs["policy"][0]), float(reward[0]), bool(extras["terminated"][0]), bool(extras["time_outs"][0]),
                info)

    def oracle_steps(self) -> int | None:
        """Moves a tuner that knows the tuned screws needs from this episode's start (None if unknown)."""
        steps = self.core.oracle_steps()
        return None if steps is None else int(steps[0])


class TuningVectorEnv(VectorEnv):
    """``num_envs`` filter units as a ``gymnasium.vector.VectorEnv``, same-step autoreset.

    A finished env is reset inside ``step``; its last observation is in ``infos["final_obs"]``
    (object array, None for envs that did not finish, mask ``infos["_final_obs"]``) and its episode
    statistics in ``infos["final_info"]`` (``steps``, ``success``, ``return``, ``limit_hits``,
    ``worst_return_loss_db``; mask ``infos["_final_info"]``).

    Args:
        num_envs: units stepped together.
        env: a ``TuningEnv`` (``auto_reset = True``) to wrap instead of building one.
        render_mode: only None.
        build_kwargs: as for ``TuningGymEnv``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, env: TuningEnv | None = None, render_mode: str | None = None, **build_kwargs: Any):
        _check_kwargs(build_kwargs, num_envs_allowed=False)
        self.core = _core(env, num_envs if env is None else env.num_envs, True, build_kwargs)
        self.num_envs = self.core.num_envs
        self.render_mode = render_mode
        m, dim = self.core.num_actions, self.core.observation.dim
        self.single_action_space = spaces.Box(-1.0, 1.0, (m,), np.float32)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._started = False
        self._small = self.core.num_envs <= SMALL_BATCH_STATES

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None and not self._started:
            seed = self.core.seed
        self._started = True
        with small_batches(self._small):
            obs, _ = self.core.reset(seed=seed)
        return _numpy(obs["policy"]), {"margin_db": _numpy(obs["margin_db"])}

    def step(self, actions):
        a = torch.as_tensor(np.asarray(actions, dtype=np.float32))
        with small_batches(self._small):
            obs, reward, done, extras = self.core.step(a)
        done_np = done.cpu().numpy()
        infos: dict[str, Any] = {"margin_db": _numpy(obs["margin_db"]), "_margin_db": np.ones(self.num_envs, bool)}
        if done_np.any():
            final = _numpy(extras["final_observation"]["policy"])
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done_np):  # the boundary format is one array per env
                final_obs[i] = final[i]
            episode, ids = extras["episode"], extras["episode_env_ids"].cpu().numpy()
            infos["final_obs"] = final_obs
            infos["_final_obs"] = done_np
            final_info: dict[str, Any] = {}
            for key in ("steps", "success", "return", "limit_hits", "invalid_actions", "worst_return_loss_db"):
                values = episode[key].cpu().numpy()
                column = np.zeros(self.num_envs, dtype=values.dtype)
                column[ids] = values
                final_info[key] = column
                final_info[f"_{key}"] = done_np
            infos["final_info"] = final_info
            infos["_final_info"] = done_np
        return (
            _numpy(obs["policy"]),
            reward.detach().cpu().numpy().astype(np.float64),
            extras["terminated"].cpu().numpy(),
            extras["time_outs"].cpu().numpy(),
            infos,
        )

    def close_extras(self, **kwargs: Any) -> None:
        self.core.close()


def make_env(**kwargs: Any) -> TuningGymEnv:
    """``gym.make``'s entry point: one env (``num_envs=1`` accepted).

    ``gym.make`` returns a ``gymnasium.Env``, one unit; ``num_envs`` > 1 is refused with the
    ``gym.make_vec`` call that builds the batched ``TuningVectorEnv``.
    """
    num_envs = kwargs.pop("num_envs", 1)
    if num_envs != 1:
        raise TunekitError(
            f"gym.make(..., num_envs={num_envs!r}): gym.make builds one env (a gymnasium.Env); for {num_envs} units "
            f"stepped together use gym.make_vec(id, num_envs={num_envs!r}, vectorization_mode='vector_entry_point'), "
            "a gymnasium VectorEnv on one batched TuningEnv"
        )
    return TuningGymEnv(**kwargs)


def register_envs() -> None:
    """Register the ``tunekit/*`` ids with gymnasium (idempotent)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="tunekit.env.gym:make_env",
            vector_entry_point="tunekit.env.gym:TuningVectorEnv",
            max_episode_steps=EnvSettings().max_steps,
            kwargs=dict(kwargs),
            disable_env_checker=False,
        )
