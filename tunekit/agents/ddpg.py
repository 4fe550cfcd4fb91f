"""DDPG, as Wang & Ou (2022) tune a cavity filter with it.

Deep Deterministic Policy Gradient (Lillicrap et al. 2016): a deterministic actor ``mu(s)`` and a
critic ``Q(s, a)``, both with slowly following target copies, learning off-policy from a replay
buffer. The defaults are the paper's (section 4.1, Table A1): actor and critic MLPs 300 -> 600 with
ReLU, tanh on the actor's output, learning rates 1e-4 (actor) and 1e-3 (critic), gamma 0.9, a replay
of 100,000 transitions, minibatches of 32, exploration noise scaled by an epsilon annealed from 1 to
0 over 100,000 frames. The paper does not give tau; 0.001 is the DDPG paper's.

Table A1's names (BUFFER_SIZE, EXPLORE, epsilon) and widths are those of the Keras DDPG code
yanpanlau/DDPG-Keras-Torcs. Its exploration noise (``noise = "paper"``) and its actor's
output-layer initialisation (``output_init_scale = 1e-4``) are options here; the defaults stay
Gaussian noise and PyTorch's initialisation, and ``recipes/paper/`` turns both on.

Beyond the paper, the same agent steps many environments at once: ``act`` and ``observe`` take
batches of ``num_envs`` rows, and ``updates_per_step`` sets the update-to-data ratio, gradient
updates per stored transition (fractions carry over between vector steps). The paper's single env
with one update per step is ``num_envs = 1, updates_per_step = 1``.

Time-outs are not terminal: the training loop hands ``observe`` the true next state of every
transition (the terminal observation of an env that auto-reset) and a ``terminated`` flag that is
true only where the spec was met, so a transition cut by the 200-step limit still bootstraps.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from tunekit.agents.off_policy import OffPolicyAgent
from tunekit.agents.params import DDPGParams
from tunekit.agents.networks import soft_update


class DDPG(OffPolicyAgent):
    """Deep Deterministic Policy Gradient with the paper's hyper-parameters as defaults.

    Keyword parameters: the fields of ``DDPGParams`` (``tunekit list agent`` shows them).
    """

    Params = DDPGParams
    algorithm = "ddpg"
    CRITICS = ("critic",)

    def update(self) -> dict[str, torch.Tensor]:
        """One gradient step of critic and actor on a minibatch, then the soft target updates."""
        obs, next_obs, batch = self._minibatch()
        with torch.no_grad():
            next_q = self.critic_target(torch.cat([next_obs, self.actor_target(next_obs)], dim=1)).squeeze(1)
            target = batch["rewards"] + self.gamma * (1.0 - batch["terminated"]) * next_q
        q = self.critic(torch.cat([obs, batch["actions"]], dim=1)).squeeze(1)
        critic_loss = F.mse_loss(q, target)
        self._step(self.critic_optimizer, critic_loss, self.critic_parameters)

        actor_loss = -self.critic(torch.cat([obs, self.actor(obs)], dim=1)).mean()
        self._step(self.actor_optimizer, actor_loss, self.actor.parameters())

        soft_update(self.critic_target, self.critic, self.tau)
        soft_update(self.actor_target, self.actor, self.tau)
        self.updates += 1
        return {"loss/critic": critic_loss.detach(), "loss/actor": actor_loss.detach(), "q/batch": q.detach().mean()}
