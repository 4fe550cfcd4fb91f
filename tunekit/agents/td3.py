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

from typing import Any

import torch
import torch.nn.functional as F

from tunekit.agents.off_policy import OffPolicyAgent
from tunekit.agents.params import TD3Params
from tunekit.agents.base import EnvInfo


class TD3(OffPolicyAgent):
    """Twin Delayed DDPG.

    Keyword parameters: the fields of ``TD3Params`` (``tunekit list agent`` shows them).
    """

    Params = TD3Params
    algorithm = "td3"
    CRITICS = ("critic1", "critic2")

    def __init__(self, *, device: str = "cpu", **params: Any):
        super().__init__(device=device, **params)
        self.policy_delay = self.params.policy_delay
        self.target_noise, self.target_noise_clip = self.params.target_noise, self.params.target_noise_clip

    def setup(self, env_info: EnvInfo, seed: int) -> None:
        super().setup(env_info, seed)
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
            self._last_actor_loss = self._actor_step(
                self.critic1, lambda: -self.critic1(torch.cat([obs, self.actor(obs)], dim=1)).mean())
            self.soft_update_all()  # actor and both critics' targets
        return {"loss/critic": critic_loss.detach(), "loss/actor": self._last_actor_loss, "q/batch": q1.detach().mean()}

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "last_actor_loss": self._last_actor_loss.cpu().clone()}

    def load_state_dict(self, state: dict[str, Any], weights_only: bool = False) -> None:
        super().load_state_dict(state, weights_only)
        if not weights_only:
            self._last_actor_loss = state["last_actor_loss"].to(self.device)
