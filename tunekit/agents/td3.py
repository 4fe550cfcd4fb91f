"""TD3: twin critics, target policy smoothing and delayed actor updates (Fujimoto et al. 2018).

Three changes to DDPG against its over-estimated Q-values:

1. *twin critics*: two critics learn the same target, which takes the smaller of their two target
   values (clipped double Q-learning);
2. *target policy smoothing*: the target action is the target actor's plus clipped Gaussian noise,
   so the critic cannot exploit a narrow peak of its own estimate;
3. *delayed actor updates*: the actor and all targets move once every ``policy_delay`` critic updates.

Batched over ``num_envs`` environments like DDPG, with the same update-to-data ratio
(``updates_per_step``) and the same bootstrapping through time-outs. Action bounds are per-screw
tensors; noise scales are fractions of each screw's half range.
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


class TD3(Agent):
    """Twin Delayed DDPG.

    Args:
        hidden: hidden layer widths of the actor and of each critic.
        activation: activation of the hidden layers.
        lr_actor: actor learning rate (Adam).
        lr_critic: learning rate of both critics (Adam).
        gamma: discount factor.
        tau: soft target update rate.
        buffer_size: replay capacity, transitions.
        batch_size: minibatch size.
        learning_starts: transitions stored before the first update.
        updates_per_step: critic updates per stored transition (update-to-data ratio).
        policy_delay: critic updates per actor (and target) update.
        target_noise: std of the target policy smoothing noise, fraction of the half action range.
        target_noise_clip: the smoothing noise is clipped to +- this.
        noise: exploration noise, ``gaussian`` or Ornstein-Uhlenbeck (``ou``).
        noise_sigma: exploration noise scale at epsilon = 1, fraction of the half action range.
        ou_theta: mean reversion of the OU noise.
        explore_frames: frames over which epsilon anneals from epsilon_start to epsilon_end.
        epsilon_start: epsilon at the first frame.
        epsilon_end: epsilon after explore_frames.
        random_frames: frames at the start whose actions are uniform random.
        normalize_observations: feed the networks running-normalised features.
        max_grad_norm: clip gradient norms to this (None: no clipping).
    """

    def __init__(
        self,
        hidden: tuple[int, ...] = (256, 256),
        activation: str = "relu",
        lr_actor: float = 3e-4,
        lr_critic: float = 3e-4,
        gamma: float = 0.9,
        tau: float = 0.005,
        buffer_size: int = 100_000,
        batch_size: int = 256,
        learning_starts: int = 256,
        updates_per_step: float = 1.0,
        policy_delay: int = 2,
        target_noise: float = 0.2,
        target_noise_clip: float = 0.5,
        noise: NoiseKind = "gaussian",
        noise_sigma: float = 0.2,
        ou_theta: float = 0.15,
        explore_frames: int = 0,
        epsilon_start: float = 1.0,
        epsilon_end: float = 1.0,
        random_frames: int = 0,
        normalize_observations: bool = False,
        max_grad_norm: float | None = None,
        device: str = "cpu",
    ):
        if not 0.0 <= gamma <= 1.0:
            raise TunekitError(f"agent.gamma = {gamma}: must lie in [0, 1]")
        if not 0.0 < tau <= 1.0:
            raise TunekitError(f"agent.tau = {tau}: must lie in (0, 1]")
        if policy_delay < 1:
            raise TunekitError(f"agent.policy_delay = {policy_delay}: must be at least 1")
        if batch_size < 1 or buffer_size < 1:
            raise TunekitError("agent.batch_size and agent.buffer_size must be at least 1")
        self.hidden = list(hidden)
        self.activation = activation
        self.lr_actor, self.lr_critic = lr_actor, lr_critic
        self.gamma, self.tau = gamma, tau
        self.buffer_size, self.batch_size = buffer_size, batch_size
        self.update_ratio = UpdateRatio(updates_per_step, learning_starts)
        self.policy_delay = policy_delay
        self.target_noise, self.target_noise_clip = target_noise, target_noise_clip
        self.noise_kind, self.noise_sigma, self.ou_theta = noise, noise_sigma, ou_theta
        # With explore_frames = 0 the schedule is constant at epsilon_end (plain TD3).
        self.epsilon = LinearSchedule(epsilon_start, epsilon_end, explore_frames)
        self.random_frames = random_frames
        self.normalize_observations = normalize_observations
        self.max_grad_norm = max_grad_norm
        self.device = torch.device(device)

    # -- building -------------------------------------------------------------------------------
    def setup(self, spec: EnvSpec, seed: int) -> None:
        super().setup(spec, seed)
        self.bounds = ActionBounds(spec, self.device, "td3")
        obs_dim, m = spec.observation_dim, spec.num_screws
        with torch.random.fork_rng(devices=[]):  # initial weights depend on the seed only
            torch.manual_seed(seed)
            self.actor = mlp(obs_dim, self.hidden, m, self.activation, "tanh").to(self.device)
            self.critic1 = mlp(obs_dim + m, self.hidden, 1, self.activation).to(self.device)
            self.critic2 = mlp(obs_dim + m, self.hidden, 1, self.activation).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic1_target = copy.deepcopy(self.critic1).requires_grad_(False)
        self.critic2_target = copy.deepcopy(self.critic2).requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.lr_actor, **adam_options(self.device))
        self.critic_optimizer = torch.optim.Adam(
            [*self.critic1.parameters(), *self.critic2.parameters()], lr=self.lr_critic, **adam_options(self.device)
        )
        self.normalizer = RunningNormalizer(obs_dim).to(self.device) if self.normalize_observations else None
        # Actions are stored in the actor's [-1, 1] units.
        self.replay = ReplayBuffer(self.buffer_size, transition_fields(obs_dim, m), self.device)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.noise = make_noise(self.noise_kind, self.noise_sigma, spec.num_envs, m, self.device,
                                **({"theta": self.ou_theta} if self.noise_kind == "ou" else {}))
        self.frames = 0
        self.updates = 0
        self._last_actor_loss = torch.zeros((), device=self.device)

    # -- acting ---------------------------------------------------------------------------------
    def _features(self, observations: TensorDict | torch.Tensor) -> torch.Tensor:
        x = observations["policy"] if isinstance(observations, TensorDict) else observations
        x = x.to(self.device, torch.float32)
        return self.normalizer(x) if self.normalizer is not None else x

    @torch.no_grad()
    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        """``(n, m)`` screw actions; with ``explore`` exploration noise is added (then clipped)."""
        u = self.actor(self._features(observations))
        if explore:
            if self.frames < self.random_frames:
                u = torch.rand(u.shape, device=self.device, generator=self.generator) * 2 - 1
            else:
                epsilon = self.epsilon(self.frames)
                u = (u + epsilon * self.noise.sample(self.generator, rows=u.shape[0])).clamp(-1.0, 1.0)
        return self.bounds.to_env(u)

    def reset(self, env_ids: torch.Tensor) -> None:
        self.noise.reset(env_ids)

    @torch.no_grad()
    def q_values(self, observations: TensorDict) -> torch.Tensor:
        x = self._features(observations)
        return self.critic1(torch.cat([x, self.actor(x)], dim=1)).squeeze(1)

    # -- learning -------------------------------------------------------------------------------
    def observe(self, observations, actions, rewards, next_observations, terminated, dones):
        obs = observations["policy"].to(self.device, torch.float32)
        if self.normalizer is not None:
            self.normalizer.update(obs)
        self.replay.add(
            observations=obs,
            actions=self.bounds.to_unit(actions),
            rewards=rewards.to(self.device, torch.float32),
            next_observations=next_observations["policy"].to(self.device, torch.float32),
            terminated=terminated.to(self.device, torch.float32),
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
        """One critic step on a minibatch; every ``policy_delay``-th also an actor step and the targets."""
        batch = self.replay.sample(self.batch_size, self.generator)
        obs, next_obs, actions = batch["observations"], batch["next_observations"], batch["actions"]
        if self.normalizer is not None:
            obs, next_obs = self.normalizer(obs), self.normalizer(next_obs)
        with torch.no_grad():
            smoothing = torch.randn(actions.shape, device=self.device, generator=self.generator) * self.target_noise
            smoothing = smoothing.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(next_obs) + smoothing).clamp(-1.0, 1.0)
            next_input = torch.cat([next_obs, next_actions], dim=1)
            next_q = torch.minimum(self.critic1_target(next_input), self.critic2_target(next_input)).squeeze(1)
            target = batch["rewards"] + self.gamma * (1.0 - batch["terminated"]) * next_q
        current = torch.cat([obs, actions], dim=1)
        q1, q2 = self.critic1(current).squeeze(1), self.critic2(current).squeeze(1)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if self.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_([*self.critic1.parameters(), *self.critic2.parameters()], self.max_grad_norm)
        self.critic_optimizer.step()
        self.updates += 1

        if self.updates % self.policy_delay == 0:
            actor_loss = -self.critic1(torch.cat([obs, self.actor(obs)], dim=1)).mean()
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
            if self.max_grad_norm is not None:
                torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            self.actor_optimizer.step()
            soft_update(self.critic1_target, self.critic1, self.tau)
            soft_update(self.critic2_target, self.critic2, self.tau)
            soft_update(self.actor_target, self.actor, self.tau)
            self._last_actor_loss = actor_loss.detach()
        return {"loss/critic": critic_loss.detach(), "loss/actor": self._last_actor_loss, "q/batch": q1.detach().mean()}

    # -- checkpoints ----------------------------------------------------------------------------
    NETWORKS = ("actor", "critic1", "critic2", "actor_target", "critic1_target", "critic2_target")

    def state_dict(self) -> dict[str, Any]:
        # Copies, not views of the live tensors: a state taken now must not change as training goes on.
        return copy.deepcopy({
            "algorithm": "td3",
            "spec": spec_summary(self.spec),
            **{name: getattr(self, name).state_dict() for name in self.NETWORKS},
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "normalizer": self.normalizer.state_dict() if self.normalizer is not None else None,
            "replay": self.replay.state_dict(),
            "generator": self.generator.get_state(),
            "noise": self.noise.state_dict(),
            "frames": self.frames,
            "updates": self.updates,
            "update_ratio": self.update_ratio.state_dict(),
            "last_actor_loss": self._last_actor_loss.cpu(),
        })

    def load_state_dict(self, state: dict[str, Any], weights_only: bool = False) -> None:
        """Restore a checkpoint; ``weights_only`` takes the networks (evaluation), not replay and optimisers."""
        check_checkpoint("td3", state, self.spec)
        for name in self.NETWORKS:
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
        self._last_actor_loss = state["last_actor_loss"].to(self.device)
