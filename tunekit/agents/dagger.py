"""``dagger``: a student that reads only the measured sweep, taught by the z*-aware oracle.

Learning by cheating (teacher-student distillation, DAgger; Ross et al. 2011). In simulation the
environment knows each unit's tuned screws z*, so its oracle (``TuningEnv.oracle_action``: every
screw toward z* by at most one step) is a teacher that needs no learning. The student is an MLP
from the observation (``observations["policy"]``, what a bench measures too) to the move; it never
sees z* or the teacher's move.

Training (``train_with``), batched over the env's ``num_envs`` units:

1. every vector step the env's state is labelled with the teacher's move and stored, with the
   observation, in an aggregated replay of the most recent ``replay_size`` states;
2. the move made is the teacher's with probability ``beta`` (per env and step) and the student's
   otherwise; ``beta`` falls linearly from ``beta_start`` to ``beta_end`` over
   ``beta_decay_env_steps``, so the replay holds more and more of the states the student itself
   reaches (its own mistakes, labelled with the way back);
3. after each vector step, ``updates_per_step`` gradient steps on a mini-batch of the replay
   (mean squared error, or Huber, against the teacher's move).

The rsl-rl-lib ``Distillation`` algorithm was not used: its teacher is a trained network evaluated on
a privileged observation group, the oracle here is the env's own state, and it trains on the last
rollout only (no aggregated replay).

Acting (tests, ``tunekit eval``, ``tunekit apply``): the student's move, clipped to the bounds.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from tunekit.agents.base import Agent, EnvInfo, check_checkpoint, env_info_summary
from tunekit.agents.networks import adam_options, mlp
from tunekit.agents.normalization import RunningNormalizer
from tunekit.agents.params import DAggerParams
from tunekit.agents.replay import ReplayBuffer
from tunekit.errors import TunekitError
from tunekit.registry import validate_params

LOG_EVERY_STEPS = 50  # vector steps between logged losses (each log syncs a GPU once)


class DAgger(Agent):
    """A student policy on the measured sweep, trained by DAgger on the z*-aware oracle's moves.

    Keyword parameters: the fields of ``DAggerParams`` (``tunekit list agent`` shows them).
    """

    Params = DAggerParams

    def __init__(self, *, device: str = "cpu", **params: Any):
        p = validate_params(DAggerParams, params, "agent")
        self.hidden_dims = list(p.hidden_dims)
        self.activation = p.activation
        self.learning_rate, self.weight_decay = p.learning_rate, p.weight_decay
        self.batch_size, self.updates_per_step = p.batch_size, p.updates_per_step
        self.replay_size, self.learning_starts = p.replay_size, p.learning_starts
        self.beta_start, self.beta_end, self.beta_decay_env_steps = p.beta_start, p.beta_end, p.beta_decay_env_steps
        self.loss = p.loss
        self.normalize_observations = p.normalize_observations
        self.device = torch.device(device)
        self.env_steps = 0
        self.updates = 0

    def setup(self, env_info: EnvInfo, seed: int) -> None:
        super().setup(env_info, seed)
        self.device = torch.device(env_info.device)
        dev = self.device
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.student = mlp(env_info.observation_dim, self.hidden_dims, env_info.num_screws, self.activation).to(dev)
        self.normalizer = RunningNormalizer(env_info.observation_dim).to(dev)
        self.optimizer = torch.optim.Adam(self.student.parameters(), lr=self.learning_rate,
                                          weight_decay=self.weight_decay, **adam_options(dev))
        self.generator = torch.Generator(device=dev).manual_seed(int(seed))
        self._low = env_info.action_low.to(dev, torch.float32)
        self._high = env_info.action_high.to(dev, torch.float32)
        self.replay: ReplayBuffer | None = None  # allocated when training starts (tests need none)

    # -- acting ---------------------------------------------------------------------------------
    def _forward(self, features: torch.Tensor) -> torch.Tensor:
        if self.normalize_observations:
            features = self.normalizer(features)
        return self.student(features)

    def _clip(self, actions: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(actions, self._high), self._low)

    def act(self, observations: TensorDict, explore: bool = False) -> torch.Tensor:
        with torch.no_grad():
            features = observations["policy"].to(self.device, torch.float32)
            return self._clip(self._forward(features))

    def beta(self) -> float:
        """Probability that the teacher's move is made at the current env step."""
        if self.beta_decay_env_steps == 0:
            return self.beta_end
        frac = min(self.env_steps / self.beta_decay_env_steps, 1.0)
        return self.beta_start + (self.beta_end - self.beta_start) * frac

    # -- training -------------------------------------------------------------------------------
    def train_with(self, env, loop) -> None:
        teacher = env.oracle_action() if hasattr(env, "oracle_action") else None
        if teacher is None:
            raise TunekitError(
                "agent.kind = 'dagger' learns from the simulator's tuned screws z* (its teacher), but this "
                "environment does not know them (measured data or a bench); train it on a simulated filter "
                "(filter.kind = 'coupling-matrix', ...) and apply the trained run to the bench"
            )
        if self.replay is None:
            self.replay = ReplayBuffer(self.replay_size, {
                "observations": ((self.env_info.observation_dim,), torch.float32),
                "teacher_actions": ((self.env_info.num_screws,), torch.float32),
            }, device=self.device)
        obs = env.get_observations()
        n = env.num_envs
        loss_sum = torch.zeros((), device=self.device)
        loss_count = 0
        while not loop.done:
            features = obs["policy"].to(self.device, torch.float32)
            teacher = self._clip(env.oracle_action().to(self.device, torch.float32))
            self.replay.add(observations=features, teacher_actions=teacher)
            if self.normalize_observations:
                self.normalizer.update(features)
            with torch.no_grad():
                student = self._clip(self._forward(features))
            lead = torch.rand(n, 1, generator=self.generator, device=self.device) < self.beta()
            actions = torch.where(lead, teacher, student)
            obs, _, _, _ = env.step(actions)
            self.env_steps += n
            if len(self.replay) >= self.learning_starts:
                for _ in range(self.updates_per_step):
                    loss_sum = loss_sum + self._update()
                    loss_count += 1
            if loss_count and loss_count >= LOG_EVERY_STEPS * self.updates_per_step:
                loop.log({"loss/imitation": loss_sum / loss_count, "dagger/beta": self.beta()})
                loss_sum, loss_count = torch.zeros((), device=self.device), 0

    def _update(self) -> torch.Tensor:
        batch = self.replay.sample(self.batch_size, self.generator)
        predicted = self._forward(batch["observations"])
        target = batch["teacher_actions"]
        if self.loss == "huber":
            loss = torch.nn.functional.huber_loss(predicted, target, delta=0.1)
        else:
            loss = torch.nn.functional.mse_loss(predicted, target)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.updates += 1
        return loss.detach()

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Student, normaliser, optimiser, counters and the sampling generator.

        The replay is not stored (it can hold hundreds of MB); a resumed run refills it from the
        states it visits, so it continues close to, not bit for bit like, the uninterrupted run.
        """
        return {
            "algorithm": "dagger", "spec": env_info_summary(self.env_info),
            "student": self.student.state_dict(), "normalizer": self.normalizer.state_dict(),
            "optimizer": self.optimizer.state_dict(), "env_steps": self.env_steps, "updates": self.updates,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any], weights_only: bool = False) -> None:
        check_checkpoint("dagger", state, self.env_info)
        self.student.load_state_dict(state["student"])
        self.normalizer.load_state_dict(state["normalizer"])
        if weights_only:
            return
        self.optimizer.load_state_dict(state["optimizer"])
        self.env_steps, self.updates = int(state["env_steps"]), int(state["updates"])
        self.generator.set_state(state["generator"].to(self.generator.get_state().device))
