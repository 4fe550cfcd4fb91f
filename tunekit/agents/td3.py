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

from typing import Annotated, Any

import torch
import torch.nn.functional as F
from pydantic import Field

from tunekit.agents.actor_critic import ActorCritic
from tunekit.agents.base import EnvSpec
from tunekit.agents.networks import soft_update
from tunekit.agents.noise import NoiseKind
from tunekit.errors import TunekitError


class TD3(ActorCritic):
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

    algorithm = "td3"
    CRITICS = ("critic1", "critic2")

    def __init__(
        self,
        hidden: tuple[Annotated[int, Field(ge=1)], ...] = (256, 256),
        activation: str = "relu",
        lr_actor: Annotated[float, Field(gt=0)] = 3e-4,
        lr_critic: Annotated[float, Field(gt=0)] = 3e-4,
        gamma: Annotated[float, Field(ge=0, le=1)] = 0.9,
        tau: Annotated[float, Field(gt=0, le=1)] = 0.005,
        buffer_size: Annotated[int, Field(ge=1)] = 100_000,
        batch_size: Annotated[int, Field(ge=1)] = 256,
        learning_starts: Annotated[int, Field(ge=0)] = 256,
        updates_per_step: Annotated[float, Field(ge=0, le=1000)] = 1.0,
        policy_delay: Annotated[int, Field(ge=1)] = 2,
        target_noise: Annotated[float, Field(ge=0)] = 0.2,
        target_noise_clip: Annotated[float, Field(ge=0)] = 0.5,
        noise: NoiseKind = "gaussian",
        noise_sigma: Annotated[float, Field(ge=0)] = 0.2,
        ou_theta: Annotated[float, Field(ge=0)] = 0.15,
        explore_frames: Annotated[int, Field(ge=0)] = 0,
        epsilon_start: Annotated[float, Field(ge=0, le=1)] = 1.0,
        epsilon_end: Annotated[float, Field(ge=0, le=1)] = 1.0,
        random_frames: Annotated[int, Field(ge=0)] = 0,
        normalize_observations: bool = False,
        max_grad_norm: Annotated[float, Field(gt=0)] | None = None,
        device: str = "cpu",
    ):
        if policy_delay < 1:
            raise TunekitError(f"agent.policy_delay = {policy_delay}: must be at least 1")
        super().__init__(
            hidden=hidden, activation=activation, lr_actor=lr_actor, lr_critic=lr_critic, gamma=gamma, tau=tau,
            buffer_size=buffer_size, batch_size=batch_size, learning_starts=learning_starts,
            updates_per_step=updates_per_step, noise=noise, noise_sigma=noise_sigma, ou_theta=ou_theta,
            explore_frames=explore_frames, epsilon_start=epsilon_start, epsilon_end=epsilon_end,
            random_frames=random_frames, normalize_observations=normalize_observations,
            max_grad_norm=max_grad_norm, device=device,
        )
        self.policy_delay = policy_delay
        self.target_noise, self.target_noise_clip = target_noise, target_noise_clip

    def setup(self, spec: EnvSpec, seed: int) -> None:
        super().setup(spec, seed)
        self._last_actor_loss = torch.zeros((), device=self.device)  # reported between actor updates

    def update(self) -> dict[str, torch.Tensor]:
        """One critic step on a minibatch; every ``policy_delay``-th also an actor step and the targets."""
        obs, next_obs, batch = self._minibatch()
        actions = batch["actions"]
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
        self._step(self.critic_optimizer, critic_loss, self.critic_parameters)
        self.updates += 1

        if self.updates % self.policy_delay == 0:
            actor_loss = -self.critic1(torch.cat([obs, self.actor(obs)], dim=1)).mean()
            self._step(self.actor_optimizer, actor_loss, self.actor.parameters())
            soft_update(self.critic1_target, self.critic1, self.tau)
            soft_update(self.critic2_target, self.critic2, self.tau)
            soft_update(self.actor_target, self.actor, self.tau)
            self._last_actor_loss = actor_loss.detach()
        return {"loss/critic": critic_loss.detach(), "loss/actor": self._last_actor_loss, "q/batch": q1.detach().mean()}

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "last_actor_loss": self._last_actor_loss.cpu().clone()}

    def load_state_dict(self, state: dict[str, Any], weights_only: bool = False) -> None:
        super().load_state_dict(state, weights_only)
        if not weights_only:
            self._last_actor_loss = state["last_actor_loss"].to(self.device)
