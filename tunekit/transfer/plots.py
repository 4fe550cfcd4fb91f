"""The paper's Fig. 12 for a transfer run: steps per test episode per mapping, and success counts."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def plot_fig12(rows: list[dict[str, Any]], max_steps: int, path: Path) -> Path:
    """Left: tuning steps of every test episode per mapping (a failure drawn at ``max_steps`` with a
    cross). Right: episodes tuned per mapping, out of the episodes run.

    Args:
        rows: one per mapping, with ``mapping``, ``steps`` and ``success`` (per-episode lists).
        max_steps: the step limit of a test episode.
        path: the PNG to write.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r.get("steps")]
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [2.2, 1]})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, row in enumerate(rows):
        colour = colours[i % len(colours)]
        x = list(range(1, len(row["steps"]) + 1))
        left.plot(x, row["steps"], lw=0.9, color=colour, label=row["mapping"])
        failed = [j for j, ok in enumerate(row["success"]) if not ok]
        left.scatter([x[j] for j in failed], [max_steps] * len(failed), marker="x", s=14, color=colour)
    left.axhline(max_steps, color="grey", lw=0.6, ls=":")
    left.set(title="tuning steps per test episode (x: not tuned)", xlabel="test episode", ylabel="tuning steps",
             ylim=(0, max_steps * 1.08))
    left.legend(fontsize=8, loc="upper right", ncol=2)
    labels = [r["mapping"] for r in rows]
    tuned = [sum(bool(s) for s in r["success"]) for r in rows]
    total = [len(r["success"]) for r in rows]
    bars = right.bar(range(len(rows)), tuned, color=[colours[i % len(colours)] for i in range(len(rows))])
    for bar, k, n in zip(bars, tuned, total):
        right.text(bar.get_x() + bar.get_width() / 2, k + max(total, default=1) * 0.01, f"{k}/{n}", ha="center",
                   va="bottom", fontsize=8)
    right.set_xticks(range(len(rows)), labels, rotation=30, ha="right", fontsize=8)
    right.set(title="episodes tuned", ylabel="episodes", ylim=(0, max(total, default=1) * 1.12))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
