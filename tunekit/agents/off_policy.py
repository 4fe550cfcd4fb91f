"""What DDPG and TD3 share: an off-policy deterministic actor and its critics.

A tanh actor ``mu(s)`` in the actor's ``[-1, 1]`` units and critics ``Q(s, a)``, each with a slowly
following target copy; a replay buffer on the device; exploration noise scaled by an annealed
epsilon (uniform random actions for the first ``random_frames``); optional running normalisation of
the observations; ``updates_per_step`` gradient updates per stored transition; checkpoints of all of
it. A subclass names its critics (``CRITICS``) and takes one gradient step in ``update``.

Batched over ``num_envs`` environments: ``act`` and ``observe`` take one row per env. Time-outs are
not terminal: ``observe`` gets the true next state of every transition and a ``terminated`` flag that
is true only where the spec was met, so a transition cut by the step limit still bootstraps.
"""

from __future__ import annotations

import copy
from abc import abstractmethod
from typing import Any, ClassVar

import torch
from tensordict import TensorDict

from tunekit.agents.actions import ActionBounds
from tunekit.agents.base import Agent, EnvInfo, check_checkpoint, env_info_summary
from tunekit.agents.networks import adam_options, init_output_layer, mlp
from tunekit.agents.noise import LinearSchedule, make_noise
from tunekit.agents.normalization import RunningNormalizer
from tunekit.agents.params import OffPolicyParams
from tunekit.agents.replay import ReplayBuffer, UpdateRatio, transition_fields
from tunekit.errors import TunekitError
from tunekit.registry import validate_params


class OffPolicyAgent(Agent):
    """Base of DDPG and TD3: keyword parameters are the fields of ``Params`` (an ``OffPolicyParams``).

    A subclass sets ``Params`` to its own model (a subclass of ``OffPolicyParams`` adding its fields),
    reads what it adds from ``self.params`` and takes one gradient step in ``update``.
    """

    Params: ClassVar[type[OffPolicyParams]] = OffPolicyParams
    algorithm: str  # the checkpoint's "algorithm" and the name in action-space errors
    CRITICS: tuple[str, ...]  # attribute names of the critics; the first one gives q_values

    def __init__(self, *, device: str = "cpu", **params: Any):
        self.params = p = validate_params(self.Params, params, "agent")
        self.hidden_dims = list(p.hidden_dims)
        self.activation = p.activation
        self.actor_learning_rate, self.critic_learning_rate = p.actor_learning_rate, p.critic_learning_rate
        self.gamma, self.tau = p.gamma, p.tau
        self.buffer_size, self.batch_size = p.buffer_size, p.batch_size
        self.update_ratio = UpdateRatio(p.updates_per_step, p.learning_starts)
        self.noise_kind, self.noise_sigma, self.ou_theta = p.noise, p.noise_sigma, p.ou_theta
        self.paper_theta, self.paper_mu = p.paper_theta, p.paper_mu
        self.output_init_scale = p.output_init_scale
        # With explore_frames = 0 the schedule is constant at epsilon_end.
        self.epsilon = LinearSchedule(p.epsilon_start, p.epsilon_end, p.explore_frames)
        self.random_frames = p.random_frames
        self.normalize_observations = p.normalize_observations
        self.max_grad_norm = p.max_grad_norm
        self.device = torch.device(device)

    @property
    def networks(self) -> tuple[str, ...]:
        """Attribute names of every network, in checkpoint order."""
        return ("actor", *self.CRITICS, "actor_target", *(f"{name}_target" for name in self.CRITICS))

    # -- building -------------------------------------------------------------------------------
    def setup(self, env_info: EnvInfo, seed: int) -> None:
        super().setup(env_info, seed)
        self.bounds = ActionBounds(env_info, self.device, self.algorithm)
        obs_dim, m = env_info.observation_dim, env_info.num_screws
        with torch.random.fork_rng(devices=[]):  # initial weights depend on the seed only
            torch.manual_seed(seed)
            self.actor = mlp(obs_dim, self.hidden_dims, m, self.activation, "tanh").to(self.device)
            if self.output_init_scale is not None:
                init_output_layer(self.actor, self.output_init_scale)
            for name in self.CRITICS:
                setattr(self, name, mlp(obs_dim + m, self.hidden_dims, 1, self.activation).to(self.device))
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        for name in self.CRITICS:
            setattr(self, f"{name}_target", copy.deepcopy(getattr(self, name)).requires_grad_(False))
        self.critic_parameters = [p for name in self.CRITICS for p in getattr(self, name).parameters()]
        self.actor_parameters = list(self.actor.parameters())
        # every target parameter and its source, for one Polyak step over all networks (soft_update_all)
        self._targets = [p for name in ("actor", *self.CRITICS) for p in getattr(self, f"{name}_target").parameters()]
        self._sources = [p for name in ("actor", *self.CRITICS) for p in getattr(self, name).parameters()]
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.actor_learning_rate, **adam_options(self.device))
        self.critic_optimizer = torch.optim.Adam(self.critic_parameters, lr=self.critic_learning_rate, **adam_options(self.device))
        self.normalizer = RunningNormalizer(obs_dim).to(self.device) if self.normalize_observations else None
        # Actions are stored in the actor's [-1, 1] units.
        self.replay = ReplayBuffer(self.buffer_size, transition_fields(obs_dim, m), self.device)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        for key in ("noise_sigma", "paper_theta", "paper_mu"):
            count = len(_values(getattr(self, key)))
            if count not in (1, m):
                raise TunekitError(f"agent.{key} = {getattr(self, key)}: give one value or one per screw ({m}), not {count}")
        options = {"ou": {"theta": self.ou_theta}, "paper": {"theta": self.paper_theta, "mu": self.paper_mu}}
        self.noise = make_noise(self.noise_kind, self.noise_sigma, env_info.num_envs, m, self.device,
                                **options.get(self.noise_kind, {}))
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
            if self.frames < self.random_frames:
                u = torch.rand(u.shape, device=self.device, generator=self.generator) * 2 - 1
            else:
                epsilon = self.epsilon(self.frames)
                noise = self.noise.sample(self.generator, rows=u.shape[0], actions=u)
                u = (u + epsilon * noise).clamp(-1.0, 1.0)
        return self.bounds.to_env(u)

    def reset(self, env_ids: torch.Tensor) -> None:
        self.noise.reset(env_ids)

    @torch.no_grad()
    def q_values(self, observations: TensorDict) -> torch.Tensor:
        x = self._features(observations)
        return getattr(self, self.CRITICS[0])(torch.cat([x, self.actor(x)], dim=1)).squeeze(1)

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

    @abstractmethod
    def update(self) -> dict[str, torch.Tensor]:
        """One gradient step on a minibatch of the replay; the losses and the batch's mean Q."""

    def _minibatch(self) -> tuple[torch.Tensor, torch.Tensor, TensorDict]:
        """A replay minibatch with its (normalised) observations and next observations."""
        batch = self.replay.sample(self.batch_size, self.generator)
        obs, next_obs = batch["observations"], batch["next_observations"]
        if self.normalizer is not None:
            obs, next_obs = self.normalizer(obs), self.normalizer(next_obs)
        return obs, next_obs, batch

    def _actor_step(self, critic: torch.nn.Module, actor_loss) -> torch.Tensor:
        """One actor step on ``actor_loss(obs) = -critic(obs, actor(obs))``-style losses; the loss, detached.

        The critic's own weights take no gradient here: what the actor loss would add to them is never
        used (the next critic step starts with ``zero_grad``), so their weight gradients are not computed.
        The actor's gradient, through the critic's input, is the same computation either way.
        """
        frozen = [p for p in critic.parameters() if p.requires_grad]
        for p in frozen:
            p.requires_grad_(False)
        try:
            loss = actor_loss()
            self._step(self.actor_optimizer, loss, self.actor_parameters)
        finally:
            for p in frozen:
                p.requires_grad_(True)
        return loss.detach()

    def soft_update_all(self) -> None:
        """Polyak averaging of every target network toward its source (one fused op over all of them)."""
        with torch.no_grad():
            torch._foreach_lerp_(self._targets, self._sources, self.tau)

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor, parameters) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(parameters, self.max_grad_norm)
        optimizer.step()

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        # Copies, not views of the live tensors: a state taken now must not change as training goes on.
        return copy.deepcopy({
            "algorithm": self.algorithm,
            "spec": env_info_summary(self.env_info),
            **{name: getattr(self, name).state_dict() for name in self.networks},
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
        check_checkpoint(self.algorithm, state, self.env_info)
        for name in self.networks:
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


def _values(value: float | tuple[float, ...] | list[float]) -> tuple[float, ...]:
    """A scalar-or-per-screw parameter as a tuple."""
    return tuple(value) if isinstance(value, tuple | list) else (value,)
