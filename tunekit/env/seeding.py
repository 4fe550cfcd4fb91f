"""Counter-based random numbers: a pure function of ``(seed, env id, episode, stream)``.

A shared ``torch.Generator`` would make env 7's start depend on how many other envs reset before it,
so a batched env, a single gymnasium env and an evaluation run with a different batch size would all
see different starts. Hashing the counters instead (splitmix64's finaliser, in int64 torch ops) gives
every episode its own start: the same on CPU and GPU, whatever the batch, with no host sync.
"""

from __future__ import annotations

import torch

_GOLDEN = 0x9E3779B97F4A7C15
_MIX1 = 0xBF58476D1CE4E5B9
_MIX2 = 0x94D049BB133111EB

# Streams: independent draws from the same (seed, env, episode) counters.
STREAM_START = 1
STREAM_UNIT = 2
STREAM_HELD_OUT = 3  # units of held-out evaluation, a stream training never draws from
STREAM_BENCH = 4  # what a bench adds to each measurement (tunekit.filters.bench)

HELD_OUT_LIMIT = 1 << 30  # held-out unit seeds lie below it, randomised training units at or above it


def _signed(c: int) -> int:
    """A 64-bit constant as the int64 torch stores (two's complement)."""
    return c - (1 << 64) if c >= 1 << 63 else c


def _shr(x: torch.Tensor, k: int) -> torch.Tensor:
    """Logical right shift of int64 (torch's ``>>`` is arithmetic)."""
    return (x >> k) & ((1 << (64 - k)) - 1)


def mix(x: torch.Tensor) -> torch.Tensor:
    """splitmix64: int64 -> well-scrambled int64, elementwise (wrapping arithmetic)."""
    z = x + _signed(_GOLDEN)
    z = (z ^ _shr(z, 30)) * _signed(_MIX1)
    z = (z ^ _shr(z, 27)) * _signed(_MIX2)
    return z ^ _shr(z, 31)


def episode_keys(seed: int, env_ids: torch.Tensor, episodes: torch.Tensor, stream: int) -> torch.Tensor:
    """``(n,)`` int64 key of each env's episode in one stream."""
    base = mix(torch.full_like(env_ids, int(seed) & ((1 << 63) - 1)) ^ (stream << 56))
    return mix(mix(base ^ env_ids) ^ episodes)


def uniform(keys: torch.Tensor, width: int, dtype: torch.dtype) -> torch.Tensor:
    """``(n, width)`` uniform numbers in [0, 1), one row per key."""
    columns = torch.arange(width, device=keys.device, dtype=torch.int64)
    h = mix(keys[:, None] ^ mix(columns)[None, :])
    if dtype == torch.float64:
        return _shr(h, 11).to(torch.float64) * (2.0**-53)
    return _shr(h, 40).to(torch.float32).to(dtype) * (2.0**-24)


def unit_seeds(keys: torch.Tensor) -> torch.Tensor:
    """``(n,)`` non-negative int64 unit seeds (31 bits, so any filter model can take them)."""
    return _shr(mix(keys), 33)


def measurement_keys(seed: int, env_ids: torch.Tensor, episodes: torch.Tensor, measurements: torch.Tensor) -> torch.Tensor:
    """``(n,)`` int64 key of each env's next bench draw (``tunekit.filters.bench``): a pure function of
    ``(seed, env id, episode, measurements made in the episode)``."""
    return mix(episode_keys(seed, env_ids, episodes, STREAM_BENCH) ^ mix(measurements))


def training_unit_seeds(keys: torch.Tensor) -> torch.Tensor:
    """``(n,)`` unit seeds of randomised training, in [2**30, 2**31): never a held-out unit."""
    return unit_seeds(keys) | HELD_OUT_LIMIT


def held_out_unit_seeds(seed: int, count: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """``(count,)`` unit seeds of held-out evaluation, in [0, 2**30), from their own stream of ``seed``."""
    ids = torch.arange(count, device=device, dtype=torch.int64)
    return unit_seeds(episode_keys(seed, ids, torch.zeros_like(ids), STREAM_HELD_OUT)) & (HELD_OUT_LIMIT - 1)
