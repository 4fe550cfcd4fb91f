"""The preflight of ``tunekit run`` (and all of ``tunekit validate``): build everything, train nothing.

A recipe whose values each pass their type can still fail as a whole: 20 PCA components from a
filter with 11 sweep points, 10^9 envs that need more memory than the machine has, an agent that
cannot drive the env. ``preflight`` estimates what the run will allocate, then builds each
component of the recipe (filter, observation fit, rewards, env, agent networks and buffers) on the
device, so those failures come before a run folder exists, as one clear error naming the table.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel
from tunekit.recipe import Recipe
from tunekit.runs.build import build

#: a run may plan to use at most this share of the machine's (or the GPU's) memory
MEMORY_SHARE = 0.6
# bytes held per env per sweep point (S11/S21/S22 complex128, dB, observation history and the
# solver's temporaries) and per env per coupling-matrix entry (the complex linear solve, batched)
BYTES_PER_ENV_POINT = 160
BYTES_PER_ENV_MATRIX_ENTRY = 16 * 6


def memory_limit_bytes(device: str | torch.device) -> int:
    """``MEMORY_SHARE`` of the physical memory of ``device`` (the GPU's, or this machine's RAM)."""
    device = torch.device(device)
    if device.type == "cuda" and torch.cuda.is_available():
        total = torch.cuda.get_device_properties(device).total_memory
    else:
        try:
            total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):  # not POSIX: assume a modest 8 GiB machine
            total = 8 << 30
    return int(total * MEMORY_SHARE)


def estimate_memory(recipe: Recipe, num_screws: int, num_points: int) -> dict[str, int]:
    """Bytes the large allocations of a run will take, by what takes them (an upper estimate).

    Args:
        recipe: the validated recipe.
        num_screws: screws of its filter model.
        num_points: sweep points of its filter model.
    """
    order = num_screws + 2  # a coupling matrix with source and load
    per_env = BYTES_PER_ENV_POINT * num_points + BYTES_PER_ENV_MATRIX_ENTRY * order * order
    out = {"[env].num_envs training batch": recipe.env.num_envs * per_env,
           "[eval].num_envs test batch": recipe.eval.num_envs * per_env}
    if recipe.has("observation"):
        params = recipe.component("observation").params
        samples = getattr(params, "num_samples", 0) or 0
        # measured 4096 at a time; the curves themselves are kept whole (float64, plus the SVD's copy)
        out["[observation].num_samples fit"] = min(int(samples), 4096) * per_env + int(samples) * num_points * 8 * 3
    if recipe.has("agent"):
        params = recipe.component("agent").params
        capacity = int(getattr(params, "buffer_size", 0) or 0)
        features = int(getattr(recipe.component("observation").params, "n_components", num_points)
                       if recipe.has("observation") else num_points)
        # obs, next obs, action, reward, done flags per transition, float32
        out["[agent].buffer_size replay"] = capacity * (2 * features + num_screws + 3) * 4
    return out


def check_memory(recipe: Recipe, device: str, num_screws: int, num_points: int) -> None:
    """Refuse a recipe whose estimated allocations exceed ``memory_limit_bytes(device)``."""
    parts = estimate_memory(recipe, num_screws, num_points)
    total, limit = sum(parts.values()), memory_limit_bytes(device)
    if total > limit:
        largest = max(parts, key=parts.get)
        raise TunekitError(
            f"recipe {recipe.name!r} would allocate about {total / 2**30:.1f} GiB on {device} (most of it the "
            f"{largest}: {parts[largest] / 2**30:.1f} GiB), more than the {limit / 2**30:.1f} GiB this run may use "
            f"({MEMORY_SHARE:.0%} of the memory there); lower [env].num_envs, [eval].num_envs, [agent].buffer_size "
            "or [observation].num_samples"
        )


def _guarded(what: str, make):
    """``make()``, with any failure but a ``TunekitError`` reported as one naming ``what``."""
    try:
        return make()
    except TunekitError:
        raise
    except (MemoryError, torch.OutOfMemoryError) as exc:
        raise TunekitError(f"{what}: out of memory while building ({str(exc).splitlines()[0][:200] if str(exc) else ''}); "
                           "lower the batch or buffer sizes") from None
    except Exception as exc:  # a plugin's component may raise anything on values its types let through
        raise TunekitError(f"{what} cannot be built with these values: {type(exc).__name__}: {str(exc)[:300]}") from None


def preflight(recipe: Recipe, device: str) -> Any:
    """Build what ``run`` will train, on ``device``; returns the ``Built`` (None without an [agent]).

    Seeds torch with the recipe's seed first, exactly as training does, so the built components
    are the ones training would have built.

    Raises:
        TunekitError: naming the table that cannot be built, or the memory the run would need.
    """
    if not recipe.has("filter"):
        where = f" {str(recipe.path)!r}" if recipe.path else ""
        raise TunekitError(f"recipe{where} has no [filter] table, so there is nothing to tune; add one, e.g. "
                           '[filter] kind = "coupling-matrix" preset = "paper-4" (tunekit list filter shows the kinds)')
    model = _guarded("[filter]", lambda: recipe.build("filter", device=device))
    if not isinstance(model, FilterModel):
        raise TunekitError(f"[filter] kind = {recipe.component('filter').component.name!r}: {type(model).__name__} is not a "
                           "tunekit FilterModel, so nothing can be tuned with it (its plugin can check itself with "
                           "tunekit.testing)")
    check_memory(recipe, device, int(model.num_screws), int(model.frequencies_mhz.numel()))
    for path, spec in recipe.components.items():
        if path not in ("filter", "observation", "agent"):
            _guarded(f"[{path}]", lambda spec=spec: spec.build(device=device))
    if not recipe.has("agent"):
        if recipe.has("observation"):
            _guarded("[observation]", lambda: recipe.build("observation", device=device))
        return None
    torch.manual_seed(recipe.seed)
    threads, previous = recipe.train.torch_threads, torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        return _guarded("the recipe's env and agent", lambda: build(recipe, device))
    finally:
        torch.set_num_threads(previous)
