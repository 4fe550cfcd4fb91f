"""The docs' figures tables, rendered from the benchmark output they cite, and a check that they agree.

    python benchmarks/doc_tables.py            # rewrite every marked table from its results file
    python benchmarks/doc_tables.py --check    # exit 1 naming each table that differs (tests/test_doc_tables.py)

A table in ``README.md`` or ``docs/*.md`` is marked by the benchmark results it comes from::

    <!-- table: robustness benchmarks/results/robustness-delay-twin.json -->
    | ... the table, as this script renders it ... |
    <!-- /table -->

``robustness`` names a renderer below (one per benchmark's ``--json`` format) and the path a file
that the benchmark wrote with ``--json``; the command that wrote it is stored in the file and printed
under the table. A figure in a marked table is changed by running the benchmark again, never by hand.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
MARKED = re.compile(r"<!-- table: (?P<kind>[\w-]+) (?P<path>\S+) -->\n(?P<body>.*?)<!-- /table -->", re.S)


def _number(value: Any, digits: int = 4) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def robustness(data: dict[str, Any]) -> list[str]:
    """``bench_robustness.py --json``: one row per mismatch level, one column per agent."""
    columns = data["columns"]
    lines = ["| mismatch | level | pass at z* | oracle moves | " + " | ".join(columns) + " |",
             "|" + "---|" * (4 + len(columns))]
    for row in data["rows"]:
        lines.append(f"| {row['mismatch']} | {row['level']} | {row['pass_at_zstar']} | {row['oracle_moves']} | "
                     + " | ".join(row["cells"][c] for c in columns) + " |")
    return lines


def identify_population(data: dict[str, Any]) -> list[str]:
    """``bench_identify.py population --json``: each spread of each design against the served units' draws."""
    lines = ["| design | units | spread | served units' draws | twin | from | seconds |", "|---|---|---|---|---|---|---|"]
    for row in data["rows"]:
        lines.append(f"| {row['preset']} | {row['units']} | {row['spread']} | {_number(row['truth'])} | "
                     f"{_number(row['twin'])} | {row['source']} | {row['seconds']:.0f} |")
    return lines


def _span(values: list[float], fmt: str) -> str:
    """``a-b`` over the seeds (one value when they agree at this precision)."""
    low, high = fmt.format(min(values)), fmt.format(max(values))
    return low if low == high else f"{low}-{high}"


def quickstart(data: dict[str, Any]) -> list[str]:
    """``bench_quickstart.py --json``: the README's summary over the seeds, each row with the command behind it."""
    rows, seeds = data["rows"], ", ".join(str(r["seed"]) for r in data["rows"])
    run = "tunekit run recipes/quickstart.toml seed=N" + "".join(f" {s}" for s in data.get("sets", []))
    first = [r["env_steps_to_95"] for r in rows]
    first_95 = (f"at {_span([f for f in first if f is not None], '{:,.0f}')} env steps" if all(f is not None for f in first)
                else f"{sum(f is not None for f in first)} of {len(first)} seeds reached 95 %")
    return [
        f"| metric | seeds {seeds} | command |", "|---|---|---|",
        f"| held-out test units tuned | {_span([100 * r['success_rate'] for r in rows], '{:.0f}')} % of "
        f"{rows[0]['episodes']} | `{run}` |",
        f"| mean steps to tune (tuned units) | {_span([r['mean_steps'] for r in rows], '{:.2f}')} | `{run}` |",
        f"| steps / the oracle's, same starts, every episode | {_span([r['oracle_ratio_all'] for r in rows], '{:.2f}')} "
        f"(the oracle: {_span([r['oracle_steps'] for r in rows], '{:.2f}')} moves) | `{run}` |",
        f"| first periodic test >= 95 % | {first_95} | `{run}` |",
        f"| CPU time of the whole command, one core | {_span([r['cpu_s'] for r in rows], '{:.0f}')} s | "
        f"`python benchmarks/bench_quickstart.py` (user + system time of `{run}`) |",
    ]


def quickstart_seeds(data: dict[str, Any]) -> list[str]:
    """``bench_quickstart.py --json``: one row per seed."""
    lines = ["| seed | held-out success | mean steps (tuned) | mean steps, all (failures at the limit) | oracle moves | "
             "steps / oracle, all episodes | first test >= 95 % | CPU s, whole command |",
             "|---|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        first = "-" if r["env_steps_to_95"] is None else f"{r['env_steps_to_95']:,} env steps"
        lines.append(f"| {r['seed']} | {100 * r['success_rate']:.0f} % | {r['mean_steps']:.2f} | {r['mean_steps_all']:.2f} | "
                     f"{r['oracle_steps']:.2f} | {r['oracle_ratio_all']:.2f} | {first} | {r['cpu_s']:.0f} |")
    return lines


def scale(data: dict[str, Any]) -> list[str]:
    """``bench_scale.py --json``: per preset and agent, the mean (min-max) over the seeds (``bench_scale.table``)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_scale import table

    return table(data["rows"]).split("\n") + [f"note: {note}" for note in dict.fromkeys(data.get("notes", []))]


RENDERERS: dict[str, Callable[[Any], list[str]]] = {"scale": scale, "robustness": robustness, "identify-population": identify_population,
                                                     "quickstart": quickstart, "quickstart-seeds": quickstart_seeds}


def render(kind: str, path: str, where: str) -> str:
    """The body of a marked table: the rendered rows and the command that wrote the results."""
    if kind not in RENDERERS:
        raise SystemExit(f"{where}: no renderer {kind!r}; valid: {', '.join(RENDERERS)}")
    file = ROOT / path
    if not file.is_file():
        raise SystemExit(f"{where}: the results file {path} does not exist (run the benchmark with --json {path})")
    data = json.loads(file.read_text(encoding="utf-8"))
    command = data.get("command")
    lines = RENDERERS[kind](data)
    if command:
        lines += ["", f"(`{command}`, results in `{path}`)"]
    return "\n".join(lines) + "\n"


def documents() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def stale_tables() -> list[tuple[Path, str, str, str]]:
    """``(file, kind, results path, rendered)`` of every marked table whose text differs from its rendering."""
    out = []
    for doc in documents():
        text = doc.read_text(encoding="utf-8")
        for match in MARKED.finditer(text):
            where = f"{doc.relative_to(ROOT)} (table {match['kind']} {match['path']})"
            rendered = render(match["kind"], match["path"], where)
            if match["body"] != rendered:
                out.append((doc, match["kind"], match["path"], rendered))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only say which tables differ from their results")
    args = parser.parse_args()
    stale = stale_tables()
    if args.check:
        for doc, kind, path, _ in stale:
            print(f"{doc.relative_to(ROOT)}: the {kind} table differs from {path}; run python benchmarks/doc_tables.py")
        return 1 if stale else 0
    for doc in documents():
        text = doc.read_text(encoding="utf-8")
        new = MARKED.sub(lambda m: f"<!-- table: {m['kind']} {m['path']} -->\n"
                         f"{render(m['kind'], m['path'], str(doc))}<!-- /table -->", text)
        if new != text:
            doc.write_text(new, encoding="utf-8")
            print(f"rewrote the marked tables of {doc.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
