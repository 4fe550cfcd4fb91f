"""Figures of a training run, in the run folder's ``plots/`` (matplotlib, Agg backend).

- ``tuning_steps.png``: steps of every training episode and of every test episode (Wang & Ou
  2022, Fig. 8); a failed episode counts its full ``max_steps``;
- ``reward_q.png``: accumulated training reward and the mean Q-value of a fixed state set (Fig. 10);
- ``s11_curves.png``: S11 along a few greedy test episodes against the spec line (Fig. 11).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from tunekit.env.evaluation import evaluation_units

S11_EPISODES = 4


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_run(folder, built=None) -> list[Path]:
    """Draw every figure the run's metrics (and, given ``built``, its trained agent) allow."""
    records = folder.read_metrics()
    folder.plots_dir.mkdir(exist_ok=True)
    paths = []
    episodes = [r for r in records if r.get("type") == "episode"]
    tests = [r for r in records if r.get("type") == "test"]
    if episodes or tests:
        paths.append(plot_tuning_steps(episodes, tests, folder.inside("plots/tuning_steps.png", "plot")))
    if episodes:
        paths.append(plot_reward_q(episodes, folder.inside("plots/reward_q.png", "plot")))
    if built is not None:
        paths.append(plot_s11_curves(built, folder.inside("plots/s11_curves.png", "plot")))
    return paths


def plot_tuning_steps(episodes: list[dict[str, Any]], tests: list[dict[str, Any]], path: Path) -> Path:
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    if episodes:
        x = [r["episode"] for r in episodes]
        left.plot(x, [r["steps"] for r in episodes], lw=0.8, color="tab:blue")
        ok = [r for r in episodes if r["success"]]
        left.scatter([r["episode"] for r in ok], [r["steps"] for r in ok], s=6, color="tab:green", label="tuned")
        left.legend(loc="upper right", fontsize=8)
    left.set(title="training episodes", xlabel="training episode", ylabel="tuning steps")
    if tests:
        for r in tests:
            steps = r.get("steps") or []
            right.scatter([r["episode"]] * len(steps), steps, s=5, alpha=0.35, color="tab:orange")
        right.plot([r["episode"] for r in tests], [r["mean_steps_all"] for r in tests], color="tab:red",
                   lw=1.2, label="mean (failure = max steps)")
        right.legend(loc="upper right", fontsize=8)
    right.set(title="test episodes", xlabel="training episodes before the test")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_reward_q(episodes: list[dict[str, Any]], path: Path) -> Path:
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8))
    x = [r["episode"] for r in episodes]
    total, accumulated = 0.0, []
    for r in episodes:
        total += r["return"]
        accumulated.append(total)
    left.plot(x, accumulated, color="tab:blue")
    left.set(title="accumulated reward", xlabel="training episode", ylabel="sum of episode returns")
    q = [(r["episode"], r["q_fixed"]) for r in episodes if r.get("q_fixed") is not None]
    if q:
        right.plot([e for e, _ in q], [v for _, v in q], color="tab:green")
    right.set(title="mean Q of a fixed state set", xlabel="training episode", ylabel="Q(s, mu(s))")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@torch.no_grad()
def s11_trajectories(built, episodes: int = S11_EPISODES) -> tuple[torch.Tensor, list[list[torch.Tensor]], list[bool]]:
    """S11 dB curves along ``episodes`` greedy test episodes from the ``[eval]`` seed's starts.

    Returns:
        frequencies ``(P,)`` MHz; per episode the list of ``(P,)`` curves from the start to its
        end; per episode whether it was tuned.
    """
    settings = built.recipe.eval
    units = evaluation_units(built.env, settings)[0].tolist()
    env = built.env.spawn(num_envs=episodes, seed=settings.seed, auto_reset=False, randomize_units=False,
                          unit_seeds=[units[i % len(units)] for i in range(episodes)],
                          max_steps=settings.max_steps or built.recipe.env.max_steps)
    agent = built.agent
    agent.reset(torch.arange(episodes, device=env.device))
    obs = env.get_observations()
    curves: list[list[torch.Tensor]] = [[obs["s11_db"][i].cpu()] for i in range(episodes)]
    for _ in range(env.max_episode_length):
        active = (~env.finished).cpu()
        if not active.any():
            break
        obs, _, _, _ = env.step(agent.act(obs, explore=False))
        s11 = obs["s11_db"].cpu()
        for i in range(episodes):
            if active[i]:
                curves[i].append(s11[i])
    return env.filter.frequencies_mhz.cpu(), curves, env.succeeded.cpu().tolist()


def plot_s11_curves(built, path: Path, episodes: int = S11_EPISODES) -> Path:
    plt = _pyplot()
    frequencies, curves, tuned = s11_trajectories(built, episodes)
    spec = built.env.spec
    f1, f2 = spec.passband_mhz
    cols = 2
    rows = (episodes + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(11, 3.4 * rows), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for i, ax in enumerate(axes.flat):
        if i >= episodes:
            ax.axis("off")
            continue
        track = curves[i]
        for t, curve in enumerate(track):
            ax.plot(frequencies, curve, lw=0.7 if 0 < t < len(track) - 1 else 1.6,
                    color=cmap(t / max(len(track) - 1, 1)), alpha=0.9)
        ax.hlines(-spec.return_loss_db, f1, f2, colors="black", linestyles="--", lw=1.2, label="spec")
        ax.axvline(f1, color="grey", lw=0.5)
        ax.axvline(f2, color="grey", lw=0.5)
        ax.set(title=f"test episode {i}: {'tuned' if tuned[i] else 'not tuned'} in {len(track) - 1} steps",
               xlabel="frequency (MHz)", ylabel="S11 (dB)")
        ax.set_ylim(bottom=max(min(float(torch.stack(track).min()), -60.0), -80.0), top=2.0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
