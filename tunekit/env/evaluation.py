"""The evaluation protocol every agent is measured by: the same seeded test episodes, side by side.

Episode ``e`` of an evaluation starts from the screws that ``tunekit.env.seeding`` derives from
``(eval.seed, e, 0)``, on unit ``units[e % len]`` (``evaluation_units``): by default held-out units,
one per episode, drawn from a stream of ``eval.seed`` that training never draws from (seeds below
2**30; randomised training draws at or above), so two agents evaluated with the same ``[eval]``
table face identical starts and units whatever their batch size.
All episodes of a batch (``eval.num_envs``, default all of them) run side by side in one env; an
env that finishes stays frozen until the batch is done.

Policy: any callable ``policy(observations: TensorDict) -> (n, m) actions``; an object with
``act(observations, explore=False)`` (a tunekit ``Agent``) works too, and its ``reset(env_ids)`` is
called before the episodes start.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDict

from tunekit.env import seeding
from tunekit.contracts import EpisodeResults, EvalResult
from tunekit.env.tuning_env import TuningEnv
from tunekit.settings import EvalSettings

Policy = Callable[[TensorDict], torch.Tensor]


def _as_policy(policy) -> tuple[Policy, Callable[[torch.Tensor], None] | None]:
    if hasattr(policy, "act"):
        return (lambda obs: policy.act(obs, explore=False)), getattr(policy, "reset", None)
    if not callable(policy):
        raise TypeError(f"policy must be callable (observations -> actions) or have act(); got {type(policy).__name__}")
    return policy, getattr(policy, "reset", None)


def _stats(values: torch.Tensor, prefix: str) -> dict[str, float]:
    """mean, median and 90th percentile (linear interpolation); NaN for no values."""
    if values.numel() == 0:
        return {f"{prefix}_mean": math.nan, f"{prefix}_median": math.nan, f"{prefix}_p90": math.nan}
    v = values.to(torch.float64)
    return {
        f"{prefix}_mean": float(v.mean()),
        f"{prefix}_median": float(torch.quantile(v, 0.5)),
        f"{prefix}_p90": float(torch.quantile(v, 0.9)),
    }


def evaluation_units(env: TuningEnv, settings: EvalSettings) -> tuple[torch.Tensor, str]:
    """The ``(k,)`` int64 unit seeds an evaluation cycles through, and what they are.

    ``eval.unit_seeds`` when given; otherwise ``eval.num_units`` (default one per episode) drawn as
    ``eval.units`` says: ``held-out`` from the held-out stream of ``eval.seed`` (never a training
    unit: a fixed training unit is skipped), ``training`` the training unit, or, for a run over
    units, the units the first training episodes of envs ``0..k-1`` draw.

    Returns:
        the seeds (CPU) and the label ``"held-out"`` or ``"training"`` (``eval.units``).
    """
    if settings.unit_seeds:
        return torch.as_tensor(settings.unit_seeds, dtype=torch.int64), settings.units
    count = settings.num_units or settings.episodes
    trained_on = env.settings
    if settings.units == "held-out":
        seeds = seeding.held_out_unit_seeds(settings.seed, count)
        if not trained_on.randomize_units:
            seeds = torch.where(seeds == trained_on.unit_seed, seeds ^ 1, seeds)
        return seeds, "held-out"
    if not trained_on.randomize_units:
        return torch.tensor([trained_on.unit_seed], dtype=torch.int64), "training"
    ids = torch.arange(count, device=env.device, dtype=torch.int64)
    return env._draw_unit_seeds(ids, torch.zeros_like(ids)).cpu(), "training"


@torch.no_grad()
def evaluate(
    env: TuningEnv | Callable[[], TuningEnv],
    policy,
    settings: EvalSettings | dict[str, Any] | None = None,
) -> EvalResult:
    """Run the evaluation protocol.

    Args:
        env: a ``TuningEnv`` (or a callable building one) whose filter model, observation (with its
            fit) and reward terms are reused; its seed and batch size are not (``[eval]`` decides).
        policy: ``policy(observations) -> (n, m)`` actions, or an agent with ``act``.
        settings: the ``[eval]`` table (``EvalSettings`` or a dict of its fields).

    Returns:
        an ``EvalResult``: ``episodes``, ``max_steps``, ``seed``, ``unit_seeds`` (the pool), ``units`` (``held-out`` or
        ``training``), ``num_units`` (distinct units), ``success_rate``;
        ``steps_mean/median/p90``: steps to tune over the successful episodes only (NaN if none);
        ``steps_all_mean/median/p90``: over all episodes, a failure counted as ``max_steps``;
        ``final_return_loss_db_mean/median/p10``: worst in-band return loss at the episode's end, dB;
        ``limit_hits_mean``: refused screw moves per episode; ``limit_hit_rate``: per screw-step;
        ``invalid_actions``: action entries that were NaN or outside [-1, 1] (clipped), in total;
        ``return_mean``: the weighted reward sum per episode;
        for models that know the tuned screws, ``oracle_steps_mean/median/p90`` (the z*-aware
        straight-line tuner that stops at the first passing state, ``TuningEnv.oracle_steps``),
        ``steps_to_zstar_mean`` (full steps to reach z* exactly, the old oracle) and
        ``steps_over_oracle_mean/median/p90`` (successful episodes, steps / max(oracle, 1));
        ``per_episode``: ``EpisodeResults``, lists ``unit_seed, steps, success, returns, final_return_loss_db,
        limit_hits, oracle_steps, steps_to_zstar`` (None entries when unknown).
    """
    if settings is None:
        settings = EvalSettings()
    elif not isinstance(settings, EvalSettings):
        settings = EvalSettings(**dict(settings))
    template = env if isinstance(env, TuningEnv) else env()
    act, reset = _as_policy(policy)
    total = settings.episodes
    batch = min(settings.num_envs, total)
    max_steps = settings.max_steps or template.max_episode_length
    pool, label = evaluation_units(template, settings)
    unit_pool = pool.tolist()
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in ("unit_seed", "steps", "success", "return", "worst", "hits", "invalid", "oracle", "zstar")}
    oracle_known = True
    for first in range(0, total, batch):
        n = min(batch, total - first)
        units = pool[torch.arange(first, first + n) % pool.numel()]
        run = template.spawn(
            num_envs=n, max_steps=max_steps, randomize_units=False, seed=settings.seed,
            first_env_id=first, unit_seeds=units, auto_reset=False,
        )
        oracle, zstar = run.oracle_steps(), run.steps_to_zstar()
        oracle_known = oracle_known and oracle is not None
        if reset is not None:
            reset(torch.arange(n, device=run.device))
        obs = run.get_observations()
        for t in range(max_steps):
            obs, _, _, _ = run.step(act(obs))
            if t % 8 == 7 and bool(run.finished.all()):
                break
        stats = run.episode_stats()
        rows["unit_seed"].append(units)
        rows["steps"].append(stats["steps"].cpu())
        rows["success"].append(stats["success"].cpu())
        rows["return"].append(stats["return"].cpu().to(torch.float64))
        rows["worst"].append(stats["worst_return_loss_db"].cpu().to(torch.float64))
        rows["hits"].append(stats["limit_hits"].cpu())
        rows["invalid"].append(stats["invalid_actions"].cpu())
        if oracle is not None:
            rows["oracle"].append(oracle.cpu())
            rows["zstar"].append(zstar.cpu())
    cat = {k: torch.cat(v) if v else None for k, v in rows.items()}
    success, steps = cat["success"], cat["steps"]
    m = template.num_actions
    oracle = cat["oracle"] if oracle_known else None
    oracle_figures: dict[str, float] = {}
    if oracle is not None:
        ratio = steps[success].to(torch.float64) / oracle[success].clamp_min(1).to(torch.float64)
        oracle_figures = {
            "oracle_steps_mean": float(oracle.to(torch.float64).mean()),
            "oracle_steps_median": float(torch.quantile(oracle.to(torch.float64), 0.5)),
            "oracle_steps_p90": float(torch.quantile(oracle.to(torch.float64), 0.9)),
            "steps_to_zstar_mean": float(cat["zstar"].to(torch.float64).mean()),
            **_stats(ratio, "steps_over_oracle"),
        }
    per_episode = EpisodeResults(
        unit_seed=cat["unit_seed"].tolist(),
        steps=steps.tolist(),
        success=success.tolist(),
        returns=cat["return"].tolist(),
        final_return_loss_db=cat["worst"].tolist(),
        limit_hits=cat["hits"].tolist(),
        oracle_steps=oracle.tolist() if oracle is not None else [None] * total,
        steps_to_zstar=cat["zstar"].tolist() if oracle is not None else [None] * total,
    )
    return EvalResult(
        episodes=total,
        max_steps=max_steps,
        seed=settings.seed,
        unit_seeds=unit_pool,
        units=label,
        num_units=len(set(unit_pool)),
        success_rate=float(success.to(torch.float64).mean()),
        **_stats(steps[success], "steps"),
        **_stats(torch.where(success, steps, torch.full_like(steps, max_steps)), "steps_all"),
        final_return_loss_db_mean=float(cat["worst"].mean()),
        final_return_loss_db_median=float(torch.quantile(cat["worst"], 0.5)),
        final_return_loss_db_p10=float(torch.quantile(cat["worst"], 0.1)),
        limit_hits_mean=float(cat["hits"].to(torch.float64).mean()),
        limit_hit_rate=float(cat["hits"].sum() / (steps.sum().clamp_min(1) * m)),
        invalid_actions=int(cat["invalid"].sum()),
        return_mean=float(cat["return"].mean()),
        per_episode=per_episode,
        **oracle_figures,
    )
