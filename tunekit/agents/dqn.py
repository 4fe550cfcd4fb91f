"""DQN on a discretised action set: the baseline the paper's authors tried before DDPG.

Each discrete action is one screw move vector. ``single-screw`` (the classic set): no-op, or one
screw turned by ``+move`` or ``-move`` for each magnitude in ``moves``, ``1 + 2 m len(moves)``
actions (``2m + 1`` with one magnitude). ``grid``: every screw at once, each by one of
``{0, +-moves}``, ``(1 + 2 len(moves))^m`` actions (81 for 4 screws and one magnitude).

Double DQN (the online net picks the next action, the target net values it), a Polyak-averaged
target network, a Huber loss, epsilon-greedy exploration annealed over frames (one frame = one
transition, so a vector step of ``n`` envs is ``n`` frames). The env receives continuous actions:
the chosen row of the move table, in action units.
"""

from __future__ import annotations

import copy
import itertools
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn

from tunekit.agents.base import Agent, EnvInfo, check_checkpoint, env_info_summary
from tunekit.agents.networks import mlp, soft_update
from tunekit.agents.noise import LinearSchedule
from tunekit.agents.normalization import RunningNormalizer
from tunekit.agents.params import DQNParams
from tunekit.agents.replay import ReplayBuffer, UpdateRatio
from tunekit.errors import TunekitError
from tunekit.registry import validate_params

MAX_ACTIONS = 4096


def move_table(num_screws: int, moves: list[float], action_set: str) -> torch.Tensor:
    """``(A, m)`` the screw move of each discrete action, in action units; row 0 is the no-op.

    Args:
        num_screws: m.
        moves: move magnitudes, action units (1.0 = one full step_size).
        action_set: ``single-screw`` (one screw per action) or ``grid`` (every combination).
    """
    if action_set == "single-screw":
        rows = [torch.zeros(num_screws)]
        for screw in range(num_screws):
            for move in moves:
                for sign in (1.0, -1.0):
                    row = torch.zeros(num_screws)
                    row[screw] = sign * move
                    rows.append(row)
        return torch.stack(rows)
    if action_set == "grid":
        values = [0.0, *[s * v for v in moves for s in (1.0, -1.0)]]
        count = len(values) ** num_screws
        if count > MAX_ACTIONS:
            raise TunekitError(
                f"agent.action_set = 'grid' with {len(moves)} move(s) on {num_screws} screws gives {count} discrete "
                f"actions (more than {MAX_ACTIONS}); use action_set = 'single-screw' or fewer moves"
            )
        return torch.tensor(list(itertools.product(values, repeat=num_screws)), dtype=torch.float32)
    raise TunekitError(f"agent.action_set {action_set!r} is not known; valid: single-screw, grid")


class DQN(Agent):
    """Double DQN with a target network and epsilon-greedy exploration over discretised screw moves."""

    Params = DQNParams

    def __init__(self, *, device: str = "cpu", **params: Any):
        p = validate_params(DQNParams, params, "agent")
        self.action_set = p.action_set
        self.moves = [float(v) for v in p.moves]
        self.hidden_dims = list(p.hidden_dims)
        self.activation = p.activation
        self.learning_rate = p.learning_rate
        self.gamma = p.gamma
        self.buffer_size = p.buffer_size
        self.batch_size = p.batch_size
        self.learning_starts = p.learning_starts
        self.update_ratio = UpdateRatio(p.updates_per_step, max(p.learning_starts, p.batch_size))
        self.tau = p.tau
        self.epsilon = LinearSchedule(p.epsilon_start, p.epsilon_end, p.explore_frames)
        self.double = p.double
        self.max_grad_norm = p.max_grad_norm
        self.normalize_observations = p.normalize_observations
        self.device = torch.device(device)

    def setup(self, env_info: EnvInfo, seed: int) -> None:
        super().setup(env_info, seed)
        self.device = torch.device(env_info.device)
        low = env_info.action_low.to(self.device, torch.float32)
        high = env_info.action_high.to(self.device, torch.float32)
        table = move_table(env_info.num_screws, self.moves, self.action_set).to(self.device)
        self.table = torch.maximum(torch.minimum(table, high), low)
        self.num_actions = self.table.shape[0]
        with torch.random.fork_rng(devices=[]):  # seeded weights without touching the global RNG
            torch.manual_seed(seed)
            self.q = mlp(env_info.observation_dim, self.hidden_dims, self.num_actions, self.activation)
        self.q = self.q.to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=self.learning_rate)
        self.normalizer = RunningNormalizer(env_info.observation_dim).to(self.device)
        self.replay = ReplayBuffer(
            self.buffer_size,
            {
                "observations": ((env_info.observation_dim,), torch.float32),
                "actions": ((), torch.long),
                "rewards": ((), torch.float32),
                "next_observations": ((env_info.observation_dim,), torch.float32),
                "terminated": ((), torch.bool),
            },
            self.device,
        )
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.frames = 0
        self.updates = 0

    # -- acting ---------------------------------------------------------------------------------
    def _features(self, observations: TensorDict | torch.Tensor) -> torch.Tensor:
        x = observations["policy"] if isinstance(observations, TensorDict) else observations
        x = x.to(self.device, torch.float32)
        return self.normalizer(x) if self.normalize_observations else x

    def choose(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        """``(n,)`` discrete action indices: greedy, or epsilon-greedy when exploring."""
        with torch.no_grad():
            greedy = self.q(self._features(observations)).argmax(dim=1)
        if not explore:
            return greedy
        n = greedy.shape[0]
        epsilon = self.epsilon(self.frames)
        randomly = torch.rand(n, device=self.device, generator=self.generator) < epsilon
        random = torch.randint(0, self.num_actions, (n,), device=self.device, generator=self.generator)
        return torch.where(randomly, random, greedy)

    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        return self.table[self.choose(observations, explore)]

    def action_index(self, actions: torch.Tensor) -> torch.Tensor:
        """``(n,)`` the discrete action whose move is nearest to each ``(n, m)`` continuous action."""
        return torch.cdist(actions.to(self.device, torch.float32), self.table).argmin(dim=1)

    def q_values(self, observations: TensorDict) -> torch.Tensor:
        with torch.no_grad():
            return self.q(self._features(observations)).max(dim=1).values

    # -- learning -------------------------------------------------------------------------------
    def observe(self, observations, actions, rewards, next_observations, terminated, dones):
        obs = observations["policy"].to(self.device, torch.float32)
        if self.normalize_observations:
            self.normalizer.update(obs)
        self.replay.add(
            observations=obs,
            actions=self.action_index(actions),
            rewards=rewards.to(self.device, torch.float32),
            next_observations=next_observations["policy"].to(self.device, torch.float32),
            terminated=terminated.to(self.device, torch.bool),
        )
        n = obs.shape[0]
        self.frames += n
        logs: dict[str, torch.Tensor] = {}
        for _ in range(self.update_ratio.due(n, len(self.replay))):
            logs = self._update()
        if logs:
            logs["train/epsilon"] = torch.tensor(self.epsilon(self.frames))
        return logs

    def _update(self) -> dict[str, torch.Tensor]:
        batch = self.replay.sample(self.batch_size, self.generator)
        obs = self._features(batch["observations"])
        next_obs = self._features(batch["next_observations"])
        with torch.no_grad():
            next_target = self.q_target(next_obs)
            if self.double:
                pick = self.q(next_obs).argmax(dim=1, keepdim=True)
            else:
                pick = next_target.argmax(dim=1, keepdim=True)
            next_value = next_target.gather(1, pick).squeeze(1)
            target = batch["rewards"] + self.gamma * (~batch["terminated"]).float() * next_value
        q = self.q(obs).gather(1, batch["actions"][:, None]).squeeze(1)
        loss = nn.functional.smooth_l1_loss(q, target)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.q.parameters(), self.max_grad_norm)
        self.optimizer.step()
        soft_update(self.q_target, self.q, self.tau)
        self.updates += 1
        return {"loss/q": loss.detach(), "q/mean": q.detach().mean()}

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "algorithm": "dqn",
            "spec": env_info_summary(self.env_info),
            "q": self.q.state_dict(),
            "q_target": self.q_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "normalizer": self.normalizer.state_dict(),
            "replay": self.replay.state_dict(),
            "generator": self.generator.get_state(),
            "frames": self.frames,
            "updates": self.updates,
            "update_ratio": self.update_ratio.state_dict(),
            "num_actions": self.num_actions,
        }

    def load_state_dict(self, state: dict[str, Any], weights_only: bool = False) -> None:
        """Restore a checkpoint; ``weights_only`` (re-evaluation) skips the replay and optimiser."""
        check_checkpoint("dqn", state, self.env_info)
        if int(state["num_actions"]) != self.num_actions:
            raise TunekitError(
                f"DQN checkpoint has {state['num_actions']} discrete actions, this agent {self.num_actions} "
                "(another filter, action_set or moves?)"
            )
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.normalizer.load_state_dict(state["normalizer"])
        self.frames = int(state["frames"])
        self.updates = int(state["updates"])
        if weights_only:
            return
        self.optimizer.load_state_dict(state["optimizer"])
        self.replay.load_state_dict(state["replay"])
        self.generator.set_state(state["generator"])
        self.update_ratio.load_state_dict(state["update_ratio"])
