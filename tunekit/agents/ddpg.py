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

from typing import Annotated

import torch
import torch.nn.functional as F
from pydantic import Field

from tunekit.agents.actor_critic import ActorCritic
from tunekit.agents.networks import soft_update
from tunekit.agents.noise import NoiseKind


class DDPG(ActorCritic):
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
        noise: exploration noise: ``gaussian``, Ornstein-Uhlenbeck (``ou``), or ``paper``, the
            Keras DDPG code's ``theta * (mu - u) + sigma * N(0, 1)`` drawn from the actor's current
            action ``u`` (see ``tunekit.agents.noise.PaperNoise``).
        noise_sigma: noise scale at epsilon = 1, as a fraction of each screw's half action range;
            one value or one per screw (the Keras code's steering: 0.3).
        ou_theta: mean reversion of the OU noise.
        paper_theta: the ``paper`` noise's pull toward ``paper_mu``, one value or one per screw
            (the Keras code's steering, a symmetric tanh action like a screw's: 0.6).
        paper_mu: the action the ``paper`` noise pulls toward, actor units, one value or one per
            screw (the Keras code's steering: 0).
        explore_frames: frames (transitions) over which epsilon anneals (the paper: 100,000).
        epsilon_start: epsilon at the first frame (the paper: 1).
        epsilon_end: epsilon after ``explore_frames``.
        random_frames: frames at the start whose actions are uniform random (0: none, as the paper).
        normalize_observations: feed the networks running-normalised features.
        max_grad_norm: clip gradient norms to this (None: no clipping).
        output_init_scale: draw the actor's output-layer weights from ``N(0, scale^2)`` with a zero
            bias (the Keras code: 1e-4); None keeps PyTorch's default initialisation.
    """

    algorithm = "ddpg"
    CRITICS = ("critic",)

    def __init__(
        self,
        hidden: tuple[Annotated[int, Field(ge=1)], ...] = (300, 600),
        activation: str = "relu",
        lr_actor: Annotated[float, Field(gt=0)] = 1e-4,
        lr_critic: Annotated[float, Field(gt=0)] = 1e-3,
        gamma: Annotated[float, Field(ge=0, le=1)] = 0.9,
        tau: Annotated[float, Field(gt=0, le=1)] = 0.001,
        buffer_size: Annotated[int, Field(ge=1)] = 100_000,
        batch_size: Annotated[int, Field(ge=1)] = 32,
        learning_starts: Annotated[int, Field(ge=0)] = 32,
        updates_per_step: Annotated[float, Field(ge=0, le=1000)] = 1.0,
        noise: NoiseKind = "gaussian",
        noise_sigma: Annotated[float, Field(ge=0)] | tuple[Annotated[float, Field(ge=0)], ...] = 0.3,
        ou_theta: Annotated[float, Field(ge=0)] = 0.15,
        paper_theta: Annotated[float, Field(ge=0)] | tuple[Annotated[float, Field(ge=0)], ...] = 0.6,
        paper_mu: float | tuple[float, ...] = 0.0,
        explore_frames: Annotated[int, Field(ge=0)] = 100_000,
        epsilon_start: Annotated[float, Field(ge=0, le=1)] = 1.0,
        epsilon_end: Annotated[float, Field(ge=0, le=1)] = 0.0,
        random_frames: Annotated[int, Field(ge=0)] = 0,
        normalize_observations: bool = False,
        max_grad_norm: Annotated[float, Field(gt=0)] | None = None,
        output_init_scale: Annotated[float, Field(gt=0)] | None = None,
        device: str = "cpu",
    ):
        super().__init__(
            hidden=hidden, activation=activation, lr_actor=lr_actor, lr_critic=lr_critic, gamma=gamma, tau=tau,
            buffer_size=buffer_size, batch_size=batch_size, learning_starts=learning_starts,
            updates_per_step=updates_per_step, noise=noise, noise_sigma=noise_sigma, ou_theta=ou_theta,
            explore_frames=explore_frames, epsilon_start=epsilon_start, epsilon_end=epsilon_end,
            random_frames=random_frames, normalize_observations=normalize_observations,
            max_grad_norm=max_grad_norm, device=device, paper_theta=paper_theta, paper_mu=paper_mu,
            output_init_scale=output_init_scale,
        )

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
