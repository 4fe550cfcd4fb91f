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
from typing import Annotated, Any, Literal

import torch
from pydantic import Field
from tensordict import TensorDict
from torch import nn

from tunekit.agents.base import Agent, EnvInfo, check_checkpoint, env_info_summary
from tunekit.agents.networks import mlp, soft_update
from tunekit.agents.noise import LinearSchedule
from tunekit.agents.normalization import RunningNormalizer
from tunekit.agents.replay import ReplayBuffer, UpdateRatio
from tunekit.errors import TunekitError
from tunekit.settings import LayerWidths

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


    def __init__(
        self,
        action_set: Annotated[Literal["single-screw", "grid"], Field(description=(
            "``single-screw`` (no-op or one screw by +-move: 2m+1 actions per magnitude) or ``grid`` (every screw by "
            "one of {0, +-moves} at once)"))] = "single-screw",
        moves: Annotated[list[Annotated[float, Field(gt=0, le=1)]], Field(min_length=1, description=(
            "move magnitudes in action units (1.0 = one full step_size), each in (0, 1]"))] = [1.0],
        hidden: Annotated[LayerWidths, Field(description="widths of the Q network's hidden layers")] = (128, 128),
        activation: Annotated[str, Field(description="activation of the hidden layers")] = "relu",
        learning_rate: Annotated[float, Field(gt=0, description="Adam learning rate")] = 5e-4,
        gamma: Annotated[float, Field(ge=0, lt=1, description="discount factor")] = 0.95,
        buffer_size: Annotated[int, Field(ge=1, description="replay capacity, transitions")] = 100_000,
        batch_size: Annotated[int, Field(ge=1, description="transitions per gradient update")] = 256,
        learning_starts: Annotated[int, Field(ge=0, description=(
            "transitions collected before the first update"))] = 1_000,
        updates_per_step: Annotated[float, Field(ge=0, description=(
            "gradient updates per stored transition (update-to-data ratio; fractions carry over)"))] = 0.25,
        tau: Annotated[float, Field(gt=0, le=1, description=(
            "Polyak factor of the target network after every update (1.0 = hard copy)"))] = 0.005,
        epsilon_start: Annotated[float, Field(ge=0, le=1, description="exploration rate at frame 0")] = 1.0,
        epsilon_end: Annotated[float, Field(ge=0, le=1, description=(
            "exploration rate after ``explore_frames``"))] = 0.05,
        explore_frames: Annotated[int, Field(ge=0, description=(
            "frames (transitions, summed over envs) over which epsilon anneals"))] = 20_000,
        double: Annotated[bool, Field(description=(
            "double DQN (online net selects, target net evaluates); False for vanilla DQN"))] = True,
        max_grad_norm: Annotated[float, Field(gt=0, description="gradient norm clip")] = 10.0,
        normalize_observations: Annotated[bool, Field(description=(
            "scale features by running mean and variance"))] = True,
        device: str = "cpu",
    ):
        if not moves:
            raise TunekitError("agent.moves is empty; give at least one move magnitude, e.g. moves = [1.0]")
        self.action_set = action_set
        self.moves = [float(v) for v in moves]
        self.hidden = list(hidden)
        self.activation = activation
        self.learning_rate = learning_rate
        self.gamma = gamma
        self.buffer_size = buffer_size
        self.batch_size = batch_size
        self.learning_starts = learning_starts
        self.update_ratio = UpdateRatio(updates_per_step, max(learning_starts, batch_size))
        self.tau = tau
        self.epsilon = LinearSchedule(epsilon_start, epsilon_end, explore_frames)
        self.double = double
        self.max_grad_norm = max_grad_norm
        self.normalize_observations = normalize_observations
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
            self.q = mlp(env_info.observation_dim, self.hidden, self.num_actions, self.activation)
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
