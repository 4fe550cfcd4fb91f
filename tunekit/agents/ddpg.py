"""DDPG, as Wang & Ou (2022) tune a cavity filter with it.

Deep Deterministic Policy Gradient (Lillicrap et al. 2016): a deterministic actor ``mu(s)`` and a
critic ``Q(s, a)``, both with slowly following target copies, learning off-policy from a replay
buffer. The defaults are the paper's (section 4.1, Table A1): actor and critic MLPs 300 -> 600 with
ReLU, tanh on the actor's output, learning rates 1e-4 (actor) and 1e-3 (critic), gamma 0.9, a replay
of 100,000 transitions, minibatches of 32, exploration noise scaled by an epsilon annealed from 1 to
0 over 100,000 frames. The paper does not give tau; 0.001 is the DDPG paper's.

Beyond the paper, the same agent steps many environments at once: ``act`` and ``observe`` take
batches of ``num_envs`` rows, and ``updates_per_step`` sets the update-to-data ratio, gradient
updates per stored transition (fractions carry over between vector steps). The paper's single env
with one update per step is ``num_envs = 1, updates_per_step = 1``.

Time-outs are not terminal: the training loop hands ``observe`` the true next state of every
transition (the terminal observation of an env that auto-reset) and a ``terminated`` flag that is
true only where the spec was met, so a transition cut by the 200-step limit still bootstraps.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDict

from tunekit.agents.actions import ActionBounds
from tunekit.agents.base import Agent, EnvSpec, check_checkpoint, spec_summary
from tunekit.agents.networks import adam_options, mlp, soft_update
from tunekit.agents.noise import LinearSchedule, NoiseKind, make_noise
from tunekit.agents.normalization import RunningNormalizer
from tunekit.agents.replay import ReplayBuffer, UpdateRatio, transition_fields
from tunekit.errors import TunekitError


class DDPG(Agent):
    """Deep Deterministic Policy Gradient with the paper's hyper-parameters as defaults.

    Args:
        hidden: hidden layer widths of actor and critic (the paper: 300, 600).
        activation: activation of the hidden layers.
        lr_actor: actor learning rate (Adam).
        lr_critic: critic learning rate (Adam).
        gamma: discount factor.
        tau: soft target update rate, ``target <- tau * online + (1 - tau) * target``.
        buffer_size: replay capacity, transitions.
        batch_size: minibatch size.
        learning_starts: transitions stored before the first update.
        updates_per_step: gradient updates per stored transition (update-to-data ratio); with
            ``num_envs`` envs a vector step runs ``updates_per_step * num_envs`` updates.
        noise: exploration noise, ``gaussian`` or Ornstein-Uhlenbeck (``ou``).
        noise_sigma: noise scale at epsilon = 1, as a fraction of each screw's half action range.
        ou_theta: mean reversion of the OU noise.
        explore_frames: frames (transitions) over which epsilon anneals (the paper: 100,000).
        epsilon_start: epsilon at the first frame (the paper: 1).
        epsilon_end: epsilon after ``explore_frames``.
        random_frames: frames at the start whose actions are uniform random (0: none, as the paper).
        normalize_observations: feed the networks running-normalised features.
        max_grad_norm: clip gradient norms to this (None: no clipping).
    """

    def __init__(
        self,
        hidden: tuple[int, ...] = (300, 600),
        activation: str = "relu",
        lr_actor: float = 1e-4,
        lr_critic: float = 1e-3,
        gamma: float = 0.9,
        tau: float = 0.001,
        buffer_size: int = 100_000,
        batch_size: int = 32,
        learning_starts: int = 32,
        updates_per_step: float = 1.0,
        noise: NoiseKind = "gaussian",
        noise_sigma: float = 0.3,
        ou_theta: float = 0.15,
        explore_frames: int = 100_000,
        epsilon_start: float = 1.0,
        epsilon_end: float = 0.0,
        random_frames: int = 0,
        normalize_observations: bool = False,
        max_grad_norm: float | None = None,
        device: str = "cpu",
    ):
        if not 0.0 <= gamma <= 1.0:
            raise TunekitError(f"agent.gamma = {gamma}: must lie in [0, 1]")
        if not 0.0 < tau <= 1.0:
            raise TunekitError(f"agent.tau = {tau}: must lie in (0, 1]")
        if batch_size < 1 or buffer_size < 1:
            raise TunekitError("agent.batch_size and agent.buffer_size must be at least 1")
        self.hidden = list(hidden)
        self.activation = activation
        self.lr_actor, self.lr_critic = lr_actor, lr_critic
        self.gamma, self.tau = gamma, tau
        self.buffer_size, self.batch_size = buffer_size, batch_size
        self.update_ratio = UpdateRatio(updates_per_step, learning_starts)
        self.noise_kind, self.noise_sigma, self.ou_theta = noise, noise_sigma, ou_theta
        self.epsilon = LinearSchedule(epsilon_start, epsilon_end, explore_frames)
        self.random_frames = random_frames
        self.normalize_observations = normalize_observations
        self.max_grad_norm = max_grad_norm
        self.device = torch.device(device)

    # -- building -------------------------------------------------------------------------------
    def setup(self, spec: EnvSpec, seed: int) -> None:
        super().setup(spec, seed)
        self.bounds = ActionBounds(spec, self.device, "ddpg")
        obs_dim, m = spec.observation_dim, spec.num_screws
        with torch.random.fork_rng(devices=[]):  # initial weights depend on the seed only
            torch.manual_seed(seed)
            self.actor = mlp(obs_dim, self.hidden, m, self.activation, "tanh").to(self.device)
            self.critic = mlp(obs_dim + m, self.hidden, 1, self.activation).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.lr_actor, **adam_options(self.device))
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=self.lr_critic, **adam_options(self.device))
        self.normalizer = RunningNormalizer(obs_dim).to(self.device) if self.normalize_observations else None
        # Actions are stored in the actor's [-1, 1] units.
        self.replay = ReplayBuffer(self.buffer_size, transition_fields(obs_dim, m), self.device)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.noise = make_noise(self.noise_kind, self.noise_sigma, spec.num_envs, m, self.device,
                                **({"theta": self.ou_theta} if self.noise_kind == "ou" else {}))
        self.frames = 0  # transitions stored so far
        self.updates = 0

    # -- acting ---------------------------------------------------------------------------------
    def _features(self, observations: TensorDict | torch.Tensor) -> torch.Tensor:
        x = observations["policy"] if isinstance(observations, TensorDict) else observations
        x = x.to(self.device, torch.float32)
        return self.normalizer(x) if self.normalizer is not None else x

    @torch.no_grad()
    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        """``(n, m)`` screw actions; with ``explore`` the annealed noise is added (then clipped)."""
        u = self.actor(self._features(observations))
        if explore:
            n = u.shape[0]
            if self.frames < self.random_frames:
                u = torch.rand(u.shape, device=self.device, generator=self.generator) * 2 - 1
            else:
                epsilon = self.epsilon(self.frames)
                u = (u + epsilon * self.noise.sample(self.generator, rows=n)).clamp(-1.0, 1.0)
        return self.bounds.to_env(u)

    def reset(self, env_ids: torch.Tensor) -> None:
        self.noise.reset(env_ids)

    @torch.no_grad()
    def q_values(self, observations: TensorDict) -> torch.Tensor:
        x = self._features(observations)
        return self.critic(torch.cat([x, self.actor(x)], dim=1)).squeeze(1)

    # -- learning -------------------------------------------------------------------------------
    def observe(self, observations, actions, rewards, next_observations, terminated, dones):
        obs = observations["policy"].to(self.device, torch.float32)
        next_obs = next_observations["policy"].to(self.device, torch.float32)
        if self.normalizer is not None:
            self.normalizer.update(obs)
        self.replay.add(
            observations=obs, actions=self.bounds.to_unit(actions), rewards=rewards.to(self.device, torch.float32),
            next_observations=next_obs, terminated=terminated.to(self.device, torch.float32),
        )
        n = obs.shape[0]
        self.frames += n
        count = self.update_ratio.due(n, len(self.replay))
        if count == 0:
            return {}
        sums: dict[str, torch.Tensor] = {}
        for _ in range(count):
            for key, value in self.update().items():
                sums[key] = sums.get(key, 0.0) + value
        out = {key: value / count for key, value in sums.items()}
        out["epsilon"] = torch.tensor(self.epsilon(self.frames))
        return out

    def update(self) -> dict[str, torch.Tensor]:
        """One gradient step of critic and actor on a minibatch, then the soft target updates."""
        batch = self.replay.sample(self.batch_size, self.generator)
        obs, next_obs = batch["observations"], batch["next_observations"]
        if self.normalizer is not None:
            obs, next_obs = self.normalizer(obs), self.normalizer(next_obs)
        with torch.no_grad():
            next_q = self.critic_target(torch.cat([next_obs, self.actor_target(next_obs)], dim=1)).squeeze(1)
            target = batch["rewards"] + self.gamma * (1.0 - batch["terminated"]) * next_q
        q = self.critic(torch.cat([obs, batch["actions"]], dim=1)).squeeze(1)
        critic_loss = F.mse_loss(q, target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if self.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.critic_optimizer.step()

        actor_loss = -self.critic(torch.cat([obs, self.actor(obs)], dim=1)).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        if self.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        self.actor_optimizer.step()

        soft_update(self.critic_target, self.critic, self.tau)
        soft_update(self.actor_target, self.actor, self.tau)
        self.updates += 1
        return {"loss/critic": critic_loss.detach(), "loss/actor": actor_loss.detach(), "q/batch": q.detach().mean()}

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        # Copies, not views of the live tensors: a state taken now must not change as training goes on.
        return copy.deepcopy({
            "algorithm": "ddpg",
            "spec": spec_summary(self.spec),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "normalizer": self.normalizer.state_dict() if self.normalizer is not None else None,
            "replay": self.replay.state_dict(),
            "generator": self.generator.get_state(),
            "noise": self.noise.state_dict(),
            "frames": self.frames,
            "updates": self.updates,
            "update_ratio": self.update_ratio.state_dict(),
        })

    def load_state_dict(self, state: dict[str, Any], weights_only: bool = False) -> None:
        """Restore a checkpoint; ``weights_only`` takes the networks (evaluation), not replay and optimisers."""
        check_checkpoint("ddpg", state, self.spec)
        for name in ("actor", "critic", "actor_target", "critic_target"):
            getattr(self, name).load_state_dict(state[name])
        if self.normalizer is not None and state.get("normalizer") is not None:
            self.normalizer.load_state_dict(state["normalizer"])
        if weights_only:
            return
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.replay.load_state_dict(state["replay"])
        self.generator.set_state(state["generator"])
        self.noise.load_state_dict(state["noise"])
        self.frames, self.updates = int(state["frames"]), int(state["updates"])
        self.update_ratio.load_state_dict(state["update_ratio"])

