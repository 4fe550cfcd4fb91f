"""Aggregate transfer runs into the closing-note table: ``python -m tunekit.transfer.table RUN_DIR...``.

Rows are (target, mapping); columns the episodes tuned (mean and range over the runs, one run per
seed), mean steps of the tuned episodes and their ratio to the base-scale oracle. Runs are grouped
by their recipe's ``name``, so run each seed of a recipe under the same name.
"""

from __future__ import annotations

import statistics
import sys
from collections import defaultdict
from pathlib import Path

from tunekit.errors import TunekitError
from tunekit.runfolder import RunFolder


def collect(runs: list[Path]) -> dict[tuple[str, str], list[dict]]:
    table: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for run in runs:
        folder = RunFolder.open(run)
        summary = folder.read_summary()
        if summary is None or summary.results is None:
            raise TunekitError(f"{str(run)!r} holds no transfer results (its summary.json has no 'results'); "
                               "give the folders tunekit transfer wrote")
        name = folder.read_info().recipe or run.name
        for row in summary.results.values():
            if "error" not in row:
                table[(name, row["mapping"])].append(row)
    return table


def _spread(values: list[float], digits: int = 1) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    mean = statistics.fmean(values)
    if len(values) == 1:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ({min(values):.{digits}f}-{max(values):.{digits}f})"


def markdown(table: dict[tuple[str, str], list[dict]]) -> str:
    lines = ["| target recipe | mapping | runs | tuned / 100 (mean, min-max) | mean steps | steps / oracle |",
             "|---|---|---|---|---|---|"]
    for (name, mapping), rows in sorted(table.items(), key=lambda kv: (kv[0][0], _order(kv[0][1]))):
        tuned = [100.0 * r["successes"] / r["episodes"] for r in rows]
        lines.append(f"| {name} | {mapping} | {len(rows)} | {_spread(tuned)} | "
                     f"{_spread([r['mean_steps'] for r in rows])} | {_spread([r['steps_over_oracle_mean'] for r in rows], 2)} |")
    return "\n".join(lines)


def _order(mapping: str) -> tuple:
    head, _, k = mapping.rpartition("-")
    return (head, int(k)) if k.isdigit() else (mapping, 0)


if __name__ == "__main__":
    print(markdown(collect([Path(p) for p in sys.argv[1:]])))
