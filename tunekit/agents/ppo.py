"""PPO through rsl-rl-lib: tunekit builds the config, rsl-rl's own ``OnPolicyRunner`` trains.

Nothing of PPO lives here. ``TuningEnv`` already speaks rsl-rl's ``VecEnv`` contract; the adapter
below only clips the sampled Gaussian actions to the per-screw bounds (rsl-rl keeps the unclipped
sample for its log-probabilities, as it should) and hands rsl-rl the per-step ``extras["log"]``
means, not the per-env episode table it would average over unfinished episodes. The recipe's
typed parameters become rsl-rl's train config (``rsl_rl_config``); the runner logs to TensorBoard
in ``<run folder>/rsl_rl`` and writes its own ``model_<it>.pt`` files there.

Evaluation uses the actor's mean (deterministic), clipped to the bounds.
"""

from __future__ import annotations

import contextlib
import copy
import io
from pathlib import Path
from typing import Any

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from tunekit.agents.base import Agent, EnvInfo, check_checkpoint, env_info_summary
from tunekit.agents.params import PPOParams
from tunekit.errors import TunekitError
from tunekit.registry import validate_params

LOG_FOLDER = "rsl_rl"


class RslRlEnv(VecEnv):
    """The training env as rsl-rl sees it: actions clipped to the screw bounds, plain step logs,
    and only the observation groups rsl-rl reads.

    rsl-rl copies every group of the observations it is given into its rollout storage, gathers
    every group for each mini-batch and checks every group for NaN, while its networks read only
    the groups of ``obs_groups`` (``policy``). The measured groups (``s11_db``, ``s11``, ``s21``,
    ...) are for classical tuners; handing them on tripled the storage traffic of a rollout.

    Args:
        env: a ``TuningEnv`` (or the training loop's counting wrapper around one).
        action_low: ``(m,)`` lower action bounds.
        action_high: ``(m,)`` upper action bounds.
        groups: the observation groups handed to rsl-rl (None: all of them).
    """

    def __init__(self, env, action_low: torch.Tensor, action_high: torch.Tensor,
                 groups: tuple[str, ...] | None = ("policy",)):
        self.env = env
        self._groups = None if groups is None else tuple(dict.fromkeys(groups))
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.max_episode_length = env.max_episode_length
        self.device = env.device
        self.cfg = getattr(env, "cfg", {})
        self._low = action_low.to(env.device)
        self._high = action_high.to(env.device)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf = value

    def _rsl_rl_groups(self, obs: TensorDict) -> TensorDict:
        if self._groups is None:
            return obs
        return TensorDict({name: obs[name] for name in self._groups}, batch_size=obs.batch_size, device=obs.device)

    def get_observations(self) -> TensorDict:
        return self._rsl_rl_groups(self.env.get_observations())

    def step(self, actions: torch.Tensor):
        actions = torch.maximum(torch.minimum(actions, self._high), self._low)
        obs, rewards, dones, extras = self.env.step(actions)
        # rsl-rl averages extras["episode"] over all envs, finished or not; the step means are honest.
        plain = {"time_outs": extras["time_outs"], "log": extras.get("log", {})}
        return self._rsl_rl_groups(obs), rewards, dones, plain


class PPO(Agent):
    """Proximal policy optimisation, trained by rsl-rl-lib's ``OnPolicyRunner`` on many envs."""

    Params = PPOParams

    def __init__(self, *, device: str = "cpu", **params: Any):
        p = validate_params(PPOParams, params, "agent")
        self.params = p.model_dump()
        self.params["actor_hidden_dims"] = list(p.actor_hidden_dims)
        self.params["critic_hidden_dims"] = list(p.critic_hidden_dims)
        self.device = torch.device(device)
        self.runner = None
        self._pending_state: dict[str, Any] | None = None

    @staticmethod
    def check_num_envs(num_envs: int) -> None:
        """PPO learns from batches of whole rollouts; one env gives a batch too thin to learn from."""
        if num_envs < 2:
            raise TunekitError(
                f"agent.kind = 'ppo' needs a batched env, but env.num_envs = {num_envs}: rsl-rl's PPO learns from "
                "rollouts of many envs stepped together (set env.num_envs to 64 or more, e.g. env.num_envs=256), "
                "or use a step-by-step agent (ddpg, td3, dqn) for a single env"
            )

    def rsl_rl_config(self) -> dict[str, Any]:
        """rsl-rl-lib 5.x train config (``OnPolicyRunner(env, cfg, ...)``) from the recipe parameters."""
        p = self.params
        return {
            "num_steps_per_env": p["num_steps_per_env"],
            "save_interval": p["save_interval"],
            "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
            "logger": "tensorboard",
            "check_for_nan": True,
            "algorithm": {
                "class_name": "PPO",
                "learning_rate": p["learning_rate"],
                "schedule": p["schedule"],
                "desired_kl": p["desired_kl"],
                "entropy_coef": p["entropy_coef"],
                "clip_param": p["clip_param"],
                "num_learning_epochs": p["num_learning_epochs"],
                "num_mini_batches": p["num_mini_batches"],
                "gamma": p["gamma"],
                "lam": p["lam"],
                "value_loss_coef": p["value_loss_coef"],
                "max_grad_norm": p["max_grad_norm"],
                "use_clipped_value_loss": True,
            },
            "actor": {
                "class_name": "MLPModel",
                "hidden_dims": p["actor_hidden_dims"],
                "activation": p["activation"],
                "obs_normalization": p["normalize_observations"],
                "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": p["init_noise_std"], "std_type": "scalar"},
            },
            "critic": {
                "class_name": "MLPModel",
                "hidden_dims": p["critic_hidden_dims"],
                "activation": p["activation"],
                "obs_normalization": p["normalize_observations"],
            },
        }

    def setup(self, env_info: EnvInfo, seed: int) -> None:
        # One env is fine here (re-evaluating a trained policy); training checks the batch.
        super().setup(env_info, seed)
        self.device = torch.device(env_info.device)
        self._low = env_info.action_low.to(self.device, torch.float32)
        self._high = env_info.action_high.to(self.device, torch.float32)
        # A stand-alone actor of the same shape, for evaluating a loaded checkpoint without training.
        from rsl_rl.utils import resolve_class

        cfg = self.rsl_rl_config()
        actor_class, actor_cfg = resolve_class(cfg["actor"])
        sample = TensorDict({"policy": torch.zeros(1, env_info.observation_dim)}, batch_size=[1])
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self._actor = actor_class(sample, cfg["obs_groups"], "actor", env_info.num_screws, **actor_cfg).to(self.device)
        self._actor.eval()

    # -- training: rsl-rl's runner drives the env ----------------------------------------------------
    def train_with(self, env, loop) -> None:
        from rsl_rl.runners import OnPolicyRunner

        self.check_num_envs(env.num_envs)
        log_dir = self._log_dir(loop)
        # rsl-rl prints its models and a report per iteration; they go to a file next to its event
        # files, so the progress display of tunekit run stays readable.
        console = open(Path(log_dir) / "console.log", "a", encoding="utf-8") if log_dir else io.StringIO()
        try:
            with contextlib.redirect_stdout(console):
                if self._pending_state is None:  # a resumed run keeps the RNG state its checkpoint restored
                    torch.manual_seed(self.seed)  # rsl-rl samples actions from the global generator
                config = copy.deepcopy(self.rsl_rl_config())
                groups = tuple(g for names in config["obs_groups"].values() for g in names)
                vec_env = RslRlEnv(env, self._low, self._high, groups)
                self.runner = OnPolicyRunner(vec_env, config, log_dir=log_dir, device=str(self.device))
                if self._pending_state is not None:
                    self._load_into_runner(self._pending_state)
                    self._pending_state = None
                self.runner.learn(num_learning_iterations=self._iterations(env, loop), init_at_random_ep_len=False)
        finally:
            if self.runner is not None:
                if log_dir:  # the budget stops rsl-rl mid-rollout, before it saves its last model
                    with contextlib.redirect_stdout(console):
                        self.runner.save(str(Path(log_dir) / f"model_{self.runner.current_learning_iteration}.pt"))
                self._close_writer()
            console.close()

    def _iterations(self, env, loop) -> int:
        """Iterations that cover the loop's remaining budget; the loop itself stops the runner there
        (``StopTraining``), this only sizes rsl-rl's schedule and its ETA."""
        per_iteration = env.num_envs * self.params["num_steps_per_env"]
        steps = getattr(loop, "remaining_env_steps", None)
        episodes = getattr(loop, "remaining_episodes", None)
        bounds = []
        if steps is not None:
            bounds.append(-(-int(steps) // per_iteration))
        if episodes is not None:  # an episode lasts at most max_steps, so this many iterations suffice
            bounds.append(-(-int(episodes) * int(env.max_episode_length) // per_iteration) + 1)
        return max(1, min(bounds)) if bounds else 1_000_000

    @staticmethod
    def _log_dir(loop) -> str | None:
        folder = getattr(loop, "folder", None)
        path = getattr(folder, "path", folder)
        if path is None:
            return None
        out = Path(path) / LOG_FOLDER
        out.mkdir(parents=True, exist_ok=True)
        return str(out)

    def _close_writer(self) -> None:
        writer = getattr(self.runner.logger, "writer", None)
        if writer is not None and hasattr(writer, "close"):
            writer.close()

    # -- acting ---------------------------------------------------------------------------------
    def _policy(self):
        return self.runner.alg.get_policy() if self.runner is not None else self._actor

    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        policy = self._policy()
        with torch.no_grad():
            if explore:
                actions = policy(observations.to(self.device), stochastic_output=True)
            else:
                actions = policy(observations.to(self.device))
        return torch.maximum(torch.minimum(actions, self._high), self._low)

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """rsl-rl's own save dict (actor, critic, optimiser) plus the iteration.

        The rollout under way when a checkpoint is taken is not stored, so a resumed PPO run
        continues from the same weights and optimiser with a fresh rollout: close to, but not bit
        for bit, the uninterrupted run.
        """
        if self.runner is not None:
            saved = self.runner.alg.save()
            saved["iteration"] = self.runner.current_learning_iteration
            saved["learning_rate"] = self.runner.alg.learning_rate
        else:
            saved = {"actor_state_dict": self._actor.state_dict(), "iteration": 0}
        return {"algorithm": "ppo", "spec": env_info_summary(self.env_info), **saved}

    def load_state_dict(self, state: dict[str, Any], weights_only: bool = False) -> None:
        check_checkpoint("ppo", state, self.env_info)
        self._actor.load_state_dict(state["actor_state_dict"])
        if weights_only:
            return
        if self.runner is not None:
            self._load_into_runner(state)
        else:
            self._pending_state = state

    def _load_into_runner(self, state: dict[str, Any]) -> None:
        load = {"actor": True, "critic": "critic_state_dict" in state, "optimizer": "optimizer_state_dict" in state}
        self.runner.alg.load(state, load, strict=True)
        if "learning_rate" in state:  # the adaptive schedule's current value
            self.runner.alg.learning_rate = float(state["learning_rate"])
        self.runner.current_learning_iteration = int(state.get("iteration", 0))
