"""A circular replay buffer of named tensor fields, kept on the agent's device.

Every field is a preallocated ``(capacity, *shape)`` tensor; ``add`` writes a batch of ``n``
transitions (one per environment) at the write position and wraps around, so storing a vector step
is one indexed copy per field, with no Python loop over environments. ``state_dict`` holds the filled
rows and the write position, so a resumed run samples exactly what an uninterrupted one would.
"""

from __future__ import annotations

from typing import Any

import torch

from tunekit.errors import TunekitError

FieldSpec = tuple[tuple[int, ...], torch.dtype]


class ReplayBuffer:
    """Transitions in a ring of ``capacity`` rows.

    Args:
        capacity: rows kept; the oldest are overwritten once full.
        fields: ``{name: (shape, dtype)}`` of one transition, e.g.
            ``{"observations": ((20,), torch.float32), "terminated": ((), torch.bool)}``.
        device: where the rows live and where ``sample`` returns them.
    """

    def __init__(self, capacity: int, fields: dict[str, FieldSpec], device: torch.device | str = "cpu"):
        if capacity < 1:
            raise TunekitError(f"replay buffer capacity must be at least 1, got {capacity}")
        self.capacity = int(capacity)
        self.device = torch.device(device)
        self.fields = {name: (tuple(shape), dtype) for name, (shape, dtype) in fields.items()}
        self.storage = {
            name: torch.zeros((self.capacity, *shape), dtype=dtype, device=self.device)
            for name, (shape, dtype) in self.fields.items()
        }
        self.position = 0  # next row to write
        self.size = 0  # rows filled

    def __len__(self) -> int:
        return self.size

    def add(self, **batch: torch.Tensor) -> None:
        """Store ``n`` transitions; every field given as an ``(n, *shape)`` tensor."""
        if set(batch) != set(self.fields):
            raise KeyError(f"replay add() needs exactly the fields {sorted(self.fields)}, got {sorted(batch)}")
        n = next(iter(batch.values())).shape[0]
        if n > self.capacity:  # only the newest rows can survive anyway
            batch = {k: v[-self.capacity :] for k, v in batch.items()}
            n = self.capacity
        start = self.position
        rows = None if start + n <= self.capacity else (start + torch.arange(n, device=self.device)) % self.capacity
        for name, value in batch.items():
            value = value.detach().to(self.device, self.fields[name][1])
            if rows is None:  # the rows do not wrap: one contiguous block
                self.storage[name][start : start + n] = value
            else:
                self.storage[name][rows] = value
        self.position = (self.position + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """``batch_size`` rows drawn uniformly with replacement (``generator`` on the buffer's device)."""
        if self.size == 0:
            raise TunekitError("cannot sample from an empty replay buffer")
        index = torch.randint(0, self.size, (batch_size,), device=self.device, generator=generator)
        # index_select: the same rows as tensor[index], about 4x faster on the CPU (no advanced-indexing machinery)
        return {name: tensor.index_select(0, index) for name, tensor in self.storage.items()}

    def state_dict(self) -> dict[str, Any]:
        """Filled rows (on the CPU), write position and size."""
        return {
            "capacity": self.capacity,
            "position": self.position,
            "size": self.size,
            "storage": {name: tensor[: self.size].cpu().clone() for name, tensor in self.storage.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["capacity"]) != self.capacity:
            raise TunekitError(
                f"replay buffer: the checkpoint holds a buffer of capacity {state['capacity']}, this agent has {self.capacity}"
            )
        if set(state["storage"]) != set(self.fields):
            raise TunekitError(
                f"replay buffer: the checkpoint stores fields {sorted(state['storage'])}, this agent {sorted(self.fields)}"
            )
        size = int(state["size"])
        for name, tensor in state["storage"].items():
            shape, dtype = self.fields[name]
            if tuple(tensor.shape[1:]) != shape:
                raise TunekitError(
                    f"replay buffer field {name!r}: the checkpoint's rows have shape {tuple(tensor.shape[1:])}, "
                    f"this agent expects {shape} (another filter or observation?)"
                )
            self.storage[name].zero_()
            self.storage[name][:size] = tensor.to(self.device, dtype)
        self.size = size
        self.position = int(state["position"])


def transition_fields(observation_dim: int, num_actions: int, action_dtype: torch.dtype = torch.float32,
                      action_shape: tuple[int, ...] | None = None) -> dict[str, FieldSpec]:
    """The fields of an off-policy transition ``(s, a, r, s', terminated)``.

    Args:
        observation_dim: length of the policy features.
        num_actions: action dimension (continuous agents) or 1 for an action index.
        action_dtype: ``float32`` for continuous actions, ``int64`` for discrete indices.
        action_shape: override of the action shape (``()`` for a scalar index).
    """
    return {
        "observations": ((observation_dim,), torch.float32),
        "actions": (action_shape if action_shape is not None else (num_actions,), action_dtype),
        "rewards": ((), torch.float32),
        "next_observations": ((observation_dim,), torch.float32),
        "terminated": ((), torch.float32),
    }


class UpdateRatio:
    """How many gradient updates each batch of new transitions pays for (the update-to-data ratio).

    ``updates_per_step`` updates per stored transition; fractions carry over, so 0.25 with one env
    updates every fourth step and with 64 envs 16 times per vector step. Nothing is owed before the
    buffer holds ``learning_starts`` transitions.

    Args:
        updates_per_step: updates per stored transition, >= 0.
        learning_starts: transitions stored before the first update.
    """

    def __init__(self, updates_per_step: float, learning_starts: int):
        if updates_per_step < 0:
            raise TunekitError(f"agent.updates_per_step = {updates_per_step}: must be >= 0")
        self.updates_per_step = float(updates_per_step)
        self.learning_starts = max(int(learning_starts), 1)
        self.credit = 0.0

    def due(self, new_transitions: int, stored: int) -> int:
        """Updates to run now, after ``new_transitions`` were added to a buffer holding ``stored``."""
        if stored < self.learning_starts:
            return 0
        self.credit += self.updates_per_step * new_transitions
        count = int(self.credit)
        self.credit -= count
        return count

    def state_dict(self) -> dict[str, float]:
        return {"credit": self.credit}

    def load_state_dict(self, state: dict[str, float]) -> None:
        self.credit = float(state["credit"])
