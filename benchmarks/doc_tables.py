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


def _formatter(fmt: str | Callable[[float], str]) -> Callable[[float], str]:
    return fmt.format if isinstance(fmt, str) else fmt


def _span(values: list[float], fmt: str | Callable[[float], str]) -> str:
    """``a-b`` over the seeds (one value when they agree at this precision); ``fmt`` a format or a function."""
    text = _formatter(fmt)
    low, high = text(min(values)), text(max(values))
    return low if low == high else f"{low}-{high}"


def _mean_span(values: list[float], fmt: str | Callable[[float], str]) -> str:
    """``mean (min-max)`` over the seeds, the mean alone when every seed gives the same at this precision."""
    text = _formatter(fmt)
    low, high, mean = text(min(values)), text(max(values)), text(sum(values) / len(values))
    return mean if low == high else f"{mean} ({low}-{high})"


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


def _sci(value: float) -> str:
    """``8.6e-4`` (one decimal, the exponent without padding)."""
    mantissa, exponent = f"{value:.1e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _percent(share: float) -> str:
    return f"{100 * share:.0f} %"


def _conditions(data: dict[str, Any], threads: int | None = None) -> str:
    load = data["load_average"]
    threads = data.get("threads", 1) if threads is None else threads
    return (("one torch thread" if threads == 1 else f"{threads} torch threads (torch's default)")
            + f" on a {data['cpus']}-core CPU at a 1-minute load average of {load['min']:.1f}-{load['max']:.1f}, "
            + (f"{data['wall_s']:.0f} s" if data["wall_s"] < 120 else f"{data['wall_s'] / 60:.0f} minutes")
            + " wall for the whole command")


def _design(row: dict[str, Any]) -> str:
    return row["design"] + (" + coupling screws" if row["coupling_screws"] else "")


def diagnosis_extraction(data: dict[str, Any]) -> list[str]:
    """``bench_diagnosis.py --sections extraction --json``: per design, the fit alone and shared (two rows)."""
    section = data["extraction"]
    lines = ["| design | screws | N | fit | batch rms | median | p95 | sweeps <= 1e-3 | bound rms | bound <= 1e-3 | reliable | "
             "residual | ms per sweep, batched |", "|" + "---|" * 13]
    previous = None
    for r in section["rows"]:
        key = (r["design"], r["coupling_screws"])
        head = "| | | |" if key == previous else f"| {_design(r)} | {r['screws']} | {r['order']} |"
        previous = key
        lines.append(f"{head} {r['fit']} | {_sci(r['batch_rms'])} | {_sci(r['median'])} | {_sci(r['p95'])} | "
                     f"{_percent(r['under_1e3'])} | {_sci(r['bound_rms'])} | {_percent(r['bound_under_1e3'])} | "
                     f"{_percent(r['reliable'])} | {r['residual']:.2f} | {r['ms_per_sweep_batched']:.0f} |")
    noise = section["noise"]
    return lines + ["", f"{section['sweeps']} sweeps per design, {noise['magnitude_db']:g} dB / {noise['phase_deg']:g} deg "
                        f"trace noise, fixture phase loading a1, b1, a2, b2 = {', '.join(f'{v:g}' for v in section['fixture_phase'])} "
                        f"rad; {_conditions(data)}."]


def diagnosis_tuner(data: dict[str, Any]) -> list[str]:
    """``bench_diagnosis.py --sections tuner --json``: the model tuner per design against the oracle."""
    section = data["tuner"]
    plain = {r["design"]: r["sensitivity"] for r in section["rows"] if not r["coupling_screws"]}
    lines = ["| design | screws | success | mean steps | mean oracle steps | ratio | per episode |", "|---|---|---|---|---|---|---|"]
    for r in section["rows"]:
        label = _design(r)
        if r["design"] in plain and r["sensitivity"] != plain[r["design"]]:
            label += f" (sensitivity {r['sensitivity']:g})"
        lines.append(f"| {label} | {r['screws']} | {_percent(r['success_rate'])} | {r['mean_steps']:.2f} | "
                     f"{r['mean_oracle_steps']:.2f} | {r['ratio']:.2f} | {r['per_episode']:.2f} |")
    seeds = section["unit_seeds"]
    return lines + ["", f"{section['episodes']} episodes per design (eval seed {section['eval_seed']}), held-out units "
                        f"{seeds[0]}-{seeds[1]}, step {section['step']:g}, at most {section['max_steps']} steps; "
                        f"{_conditions(data)}."]


def _rms_db(values: dict[str, float], digits: int) -> str:
    return " / ".join(f"{values[k]:.{digits}f}" for k in ("median", "p90", "max"))


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2


def diagnosis_em(data: dict[str, Any]) -> list[str]:
    """``bench_diagnosis.py --sections em --json``: the documented command on the CST files, its verdicts and errors."""
    em = data["em"]
    files = f"all {em['files']}" if em["files"] == em["folder_files"] else f"the first {em['files']} of {em['folder_files']}"
    lines = ["| files | reliable | residual (median) | S11 rms dB (median / p90 / max) | S21 rms dB (median / p90 / max) | "
             "Qu, mean over cavities (median) |", "|---|---|---|---|---|---|",
             f"| {files} | {em['reliable']} ({_percent(em['reliable'] / em['files'])}) | {em['residual_median']:.2f} | "
             f"{_rms_db(em['s11_rms_db'], 3)} | {_rms_db(em['s21_rms_db'], 2)} | {em['q_unloaded_mean_median']:.0f} |"]
    high = em["files_s21_over_3db"]
    notes = [f"Fits kept from the rational start: {em['starts']['rational']}, from the design start: {em['starts']['design']}."]
    if high:
        notes.append(f"S21 rms above 3 dB: {len(high)} file{'s' if len(high) > 1 else ''} (" + ", ".join(
            f"{r['file'].split('_')[0]}: S11 {r['s11_rms_db']:.3f}, S21 {r['s21_rms_db']:.2f} dB" for r in high) + ").")
    notes.append("Alone (`tunekit diagnose FILE RECIPE --json`): " + "; ".join(
        f"{r['file'].split('_')[0]} {'reliable' if r['reliable'] else 'not reliable'}, S11 {r['s11_rms_db']:.3f} dB, "
        f"S21 {r['s21_rms_db']:.2f} dB, " + ("the same as in the batch" if r["same_as_batch"] else "DIFFERENT from the batch")
        for r in em["alone"]) + ".")
    return lines + ["", " ".join(notes), "", f"`{em['diagnose']}` ({em['files']} files in one command; DIR: the "
                    f"benchmark's `--out` folder), every command as a user runs it: {_conditions(data, em.get('threads'))}."]


def diagnosis_em_time(data: dict[str, Any]) -> list[str]:
    """``bench_diagnosis.py --sections em --json``: what a file costs from the command line, alone and in the batch."""
    em = data["em"]
    timed = max(em["alone"], key=lambda r: r["runs"])
    seconds, imports = timed["wall_s"], em["import_torch_s"]
    batch = em["batch"]
    return ["| what | wall time |", "|---|---|",
            f"| one file from the command line (`tunekit diagnose FILE RECIPE --json`, file {timed['file'].split('_')[0]}, "
            f"median of {len(seconds)}) | {_median(seconds):.1f} s ({min(seconds):.1f}-{max(seconds):.1f}), "
            f"of which the fit {timed['fit_s']:.1f} s |",
            f"| `python -c \"import torch\"` on the same machine, for reference (median of {len(imports)}) | "
            f"{_median(imports):.1f} s ({min(imports):.1f}-{max(imports):.1f}) |",
            f"| {em['files']} files in one command (the table above) | {batch['wall_s']:.0f} s: {batch['wall_s'] / em['files']:.2f} s "
            f"per file, of which the fit {batch['fit_s_mean']:.2f} s |",
            "", f"Every command as a user runs it: {_conditions(data, em.get('threads'))}."]


def _sig(value: float) -> str:
    return f"{value:#.2g}".rstrip(".")


def em_population(data: dict[str, Any]) -> list[str]:
    """``em_population.py --json``: geometry -> couplings, per group of entries (self, ports, mainline, cross)."""
    size = data["size"]
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in data["rows"]:
        i, j = r["i"], r["j"]
        group = ("self couplings" if i == j else "source-load leakage" if (i, j) == (0, size - 1)
                 else "input / output" if i == 0 or j == size - 1 else "mainline couplings" if j == i + 1 else "cross couplings")
        groups.setdefault(group, []).append(r)
    lines = ["| entries | R^2 on held-out files | moved most by | spread over the units |", "|---|---|---|---|"]
    for group in ("self couplings", "input / output", "mainline couplings", "cross couplings", "source-load leakage"):
        rows = groups.get(group)
        if not rows:
            continue
        names = [r["entry"] for r in rows]
        r2 = [r["r2"] for r in rows]
        r2_text = (", ".join(f"{v:.3f}" for v in r2) if len(rows) <= 4
                   else f"{_span(r2, lambda v: f'{v:.3f}')} (median {_median(r2):.3f})")
        by: dict[str, list[str]] = {}
        for r in rows:
            by.setdefault(r["top"][0][0], []).append(r["entry"])
        moved = "; ".join(f"`{p}`: {', '.join(e)}" for p, e in by.items())
        label = f"{group} ({', '.join(names)})" if len(rows) <= 4 else f"{group} {names[0]} .. {names[-1]} ({len(rows)})"
        lines.append(f"| {label} | {r2_text} | {moved} | {_span([r['spread'] for r in rows], _sig)} |")
    q = data["q_unloaded"]
    return lines + ["", f"{data['reliable']} reliable fits of {data['fits']}; {len(data['parameters'])} geometry parameters "
                        f"vary; ridge penalty {data['alpha']:g} on the standardised parameters, {data['folds']} folds; "
                        f"'moved most by': the parameter with the largest weight in a least-squares fit of the entry on "
                        f"all of them; Qu per cavity (median over the units) {', '.join(f'{v:.0f}' for v in q)}."]


def view(data: dict[str, Any]) -> list[str]:
    """``bench_view.py --json``: latency to the page, a production batch, the page load of long folders."""
    lat, prod, load = data["latency"], data["production"], data["load"]
    small, journal, run = lat["small_folder"], load["journal"], load["run"]
    failures = "; ".join(f"{f['serial']}: status {f['status']} after {f['steps']} steps (budget {prod['max_steps']})"
                         for f in prod["failures"])
    units = prod["units"]
    return [
        "| figure | value |", "|---|---|",
        f"| a measurement to the page (the EventSource message), median / p95 of {lat['sweeps']} sweeps "
        f"({lat['runs']} applies) | {lat['arrive_ms_median']:.0f} / {lat['arrive_ms_p95']:.0f} ms |",
        f"| a measurement to the S11 plot redrawn, median / p95 / max | {lat['drawn_ms_median']:.0f} / "
        f"{lat['drawn_ms_p95']:.0f} / {lat['drawn_ms_max']:.0f} ms |",
        f"| {units} loopback units ({units} serials, {units} unit seeds): yield | {prod['passed']} / {units} "
        f"({_percent(prod['yield'])})" + (f"; {failures}" if failures else "") + " |",
        f"| time per unit, mean / median / max (the apply, set-up to verdict) | {prod['unit_s_mean']:.1f} / "
        f"{prod['unit_s_median']:.1f} / {prod['unit_s_max']:.1f} s ({prod['steps_mean']:.1f} steps mean); "
        f"the batch {prod['batch_wall_s']:.0f} s |",
        f"| `report.html` of the {units} units | {prod['report_html_bytes']:,} bytes (one file, inline SVG); the whole "
        f"folder with journals {prod['folder_bytes'] / 1e6:.0f} MB |",
        f"| a bench journal of {load['journal_steps']:,} steps written through the `Journal` class (a Touchstone file "
        f"per sweep) | {load['journal_write_s']:.0f} s: {load['journal_records']:,} records, "
        f"{load['journal_touchstone_files']:,} Touchstone files |",
        f"| page load of that journal: `tunekit view` reads it | {journal['view_start_s']:.1f} s; state sent to the page "
        f"{journal['state_bytes'] / 1000:.0f} KB |",
        f"| the same, from `driver.get` until the page shows `step {load['journal_steps']}`, fresh browser profile | "
        f"{journal['page_shows_last_step_s']:.1f} s (DOMContentLoaded at {journal['dom_content_loaded_ms'] / 1000:.1f} s) |",
        f"| page load, a training run of {load['journal_steps']:,} env steps (quick start, {load['run_episodes']:,} "
        f"episodes): view start / page shows the last env step | {run['view_start_s']:.2f} s / "
        f"{run['page_shows_last_step_s']:.1f} s (DOMContentLoaded at {run['dom_content_loaded_ms'] / 1000:.1f} s; "
        f"state {run['state_bytes'] / 1000:.0f} KB) |",
        f"| for scale, a {small['steps']}-step apply folder (the first latency apply): cold / warm (cached) load | "
        f"{small['page_shows_last_step_s']:.1f} s / {small['reload_s']:.1f} s (DOMContentLoaded "
        f"{small['dom_content_loaded_ms'] / 1000:.1f} / {small['reload_dom_content_loaded_ms'] / 1000:.1f} s) |",
        "", f"Loopback `{data['preset']}`, coordinate search, {data.get('chromium') or 'Chromium'} headless; "
            f"{_conditions(data)}."]


def speed(data: dict[str, Any]) -> list[str]:
    """``bench_speed.py --json``: every section as the benchmark printed it, a section's title as a heading."""
    lines = [data["header"], ""]
    for section in data["sections"]:
        title, _, body = section.partition("\n")
        lines += ["#" + title, "", body.strip(), ""]
    return lines[:-1]


def _recipe_label(row: dict[str, Any]) -> str:
    return row["preset"] + (" + coupling screws" if row.get("recipe", {}).get("coupling_screws") else "")


def _jacobian_percent(value: float | None) -> str:
    if value is None:
        return "-"
    percent = 100 * value
    return "< 0.01" if percent < 0.005 else f"{percent:.2f}" if percent < 10 else f"{percent:.1f}"


def _per_seed(values: list[str], unit: str = "") -> str:
    """``a / b / c`` over the seeds, one value when they agree."""
    return (values[0] if len(set(values)) == 1 else " / ".join(values)) + unit


def _mismatch(row: dict[str, Any]) -> str:
    """What the served physics differs in from the recipe's, from the options the benchmark stored."""
    parts = [(f"{key[:-4].replace('_', ' ')} {value:g} MHz" if key.endswith("_mhz") else f"{key.replace('_', ' ')} {value:g}")
             + ("" if row["recipe_values"].get(key) is None else f" (recipe {row['recipe_values'][key]:g})")
             for key, value in row["served_options"].items()]
    if row.get("fixture"):
        parts.append(f"fixture {row['fixture'][0]:g} degrees, {1000 * row['fixture'][1]:g} ps per port")
    settings = row.get("settings") or {}
    fitted = ([f"`--coupling {' '.join(settings['couplings'])}` fitted"] if settings.get("couplings") else []) + (
        ["`--dispersion` fitted"] if settings.get("dispersion") else [])
    return f"{row['mismatch']}: " + ", ".join(parts) + (f"; {', '.join(fitted)}" if fitted else "")


def _refusal(row: dict[str, Any]) -> str:
    """A refusal's reason, short, read off the error text the command gave."""
    text = row.get("error_text") or row["verdict"]
    if m := re.search(r"near-tuned at the (\w+) .*?return loss ([\d.]+) dB for a unit 2 standard deviations out", text):
        return f"the twin fails the corner check ({m[1]} corner {m[2]} dB at 2 sigma)"
    if m := re.search(r"(\d+ of \d+) sweeps are not explained.*?residual ([\d.]+) noise units", text):
        return f"{m[1]} sweeps unexplained (worst {m[2]} noise units)"
    if m := re.search(r"misses (\S+ [+-][\d.]+) by ([\d.]+) dB rms", text):
        return f"the twin misses the held-out pose {m[1]} by {m[2]} dB rms"
    if m := re.search(r"no measurable effect: (\S+)", text):
        return f"{m[1]} named a dead screw"
    return text.removeprefix("identify: ")[:120]


def identify(data: dict[str, Any]) -> list[str]:
    """``bench_identify.py identify --json``: one row per preset and mismatch, the seeds side by side."""
    lines = ["| preset (screws: sweeps, moves) | served physics vs the recipe's | Jacobian error, max over screws "
             "(seed by seed) | median over screws | held-out S11 rms dB (worst of 3 pokes) | verdict |",
             "|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in data["rows"]:
        groups.setdefault((row["preset"], row["mismatch"]), []).append(row)
    shown: set[str] = set()
    for (preset, _), rows in groups.items():
        label = _recipe_label(rows[0])
        if preset not in shown:
            sized = next((r for r in rows if r.get("measurements") is not None), None)
            label += f" ({rows[0]['screws']}: {sized['measurements']}, {sized['moves']})" if sized else f" ({rows[0]['screws']})"
            shown.add(preset)
        maxima = [_jacobian_percent(r.get("jacobian_error_max")) for r in rows]
        medians = [r["jacobian_error_median"] for r in rows if r.get("jacobian_error_median") is not None]
        low, high = (_jacobian_percent(min(medians)), _jacobian_percent(max(medians))) if medians else ("-", "-")
        median = ("-" if not medians else f"{low} %" if low == high else "<= 0.01 %" if max(medians) < 0.00015
                  else f"{low}-{high} %")
        held = ["-" if r.get("held_out_s11_rms_db") is None else f"{r['held_out_s11_rms_db']:.4f}"
                if r["held_out_s11_rms_db"] < 0.1 else f"{r['held_out_s11_rms_db']:.3f}" for r in rows]
        explained = sum(r["verdict"] == "explained" for r in rows)
        reasons = [f"seed {r['seed']}: {_refusal(r)}" for r in rows if r["verdict"] != "explained"]
        verdict = " ; ".join(([f"explained {explained}/{len(rows)}"] if explained else [])
                             + ([f"refused {len(rows) - explained}/{len(rows)}: " + "; ".join(reasons)] if reasons else []))
        lines.append(f"| {label} | {_mismatch(rows[0])} | {'-' if set(maxima) == {'-'} else _per_seed(maxima, ' %')} | {median} | {_per_seed(held)} | "
                     f"{verdict.replace('|', '/')} |")
    seeds = sorted({r["seed"] for r in data["rows"]})
    return lines + ["", f"Seeds {', '.join(map(str, seeds))} (units {', '.join(str(1000 + s) for s in seeds)}), starts at "
                        f"z* + N(0, {data['sigma']:g}); {_conditions(data)}."]


def identify_tune(data: dict[str, Any]) -> list[str]:
    """``bench_identify.py tune --json``: the model tuner with the preset's model vs the identified twin."""
    lines = ["| preset | model tuner's model | tuned | moves, mean | + the identification's moves (one unit) | oracle moves | "
             "median moves / oracle |", "|---|---|---|---|---|---|---|"]
    twins = []
    for r in data["rows"]:
        moves = "-" if r["moves_mean"] is None else f"{r['moves_mean']:.1f}"
        plus = (f"{r['moves_mean'] + r['identification_moves']:.1f} ({r['identification_moves']} + {r['moves_mean']:.1f})"
                if r["moves_mean"] is not None and r["identification_moves"] else "-")
        ratio = "-" if r["over_oracle_median"] is None else f"{r['over_oracle_median']:.2f}"
        lines.append(f"| {_recipe_label(r)} | {r['model']} | {r['tuned']}/{r['units']} | {moves} | {plus} | "
                     f"{r['oracle_mean']:.1f} | {ratio} |")
        ident = r.get("identification") or {}
        if r["model"] == "twin" and ident:
            held = ident.get("held_out_s11_rms_db")
            twins.append(f"{_recipe_label(r)}: {ident.get('measurements')} sweeps, {ident.get('moves')} moves, Jacobian error "
                         f"max {_jacobian_percent(ident.get('jacobian_error_max'))} % over screws, held-out S11 "
                         + ("-" if held is None else f"{held:.4f}") + " dB rms")
    notes = [f"Starts at z* + N(0, {data['sigma']:g}); the twins (identified once, on unit 1001): " + "; ".join(twins) + "."] if twins else []
    return lines + ["", *notes, "", f"{_conditions(data)[0].upper()}{_conditions(data)[1:]}."]


def dagger_speed(data: dict[str, Any]) -> list[str]:
    """``bench_dagger_speed.py --json``: each run of both checkouts, then the mean ratio baseline / this."""
    commits = data["commits"]
    lines = ["| checkout | seed | s to 95 % (training) | env steps to 95 % | wall s, whole command | CPU s | "
             "held-out success |", "|---|---|---:|---:|---:|---:|---:|"]
    for r in data["rows"]:
        to_95 = "-" if r["seconds_to_95"] is None else f"{r['seconds_to_95']:.1f}"
        steps = "-" if r["env_steps_to_95"] is None else f"{r['env_steps_to_95']:,}"
        lines.append(f"| {r['tree']} ({commits[r['tree']]}) | {r['seed']} | {to_95} | {steps} | {r['wall_s']:.0f} | "
                     f"{r['cpu_s']:.0f} | {100 * r['success']:.0f} % |")
    mine = [r for r in data["rows"] if r["tree"] == "this checkout"]
    base = [r for r in data["rows"] if r["tree"] == "baseline"]
    ratios = []
    for key, label in (("seconds_to_95", "training to 95 %"), ("wall_s", "the whole command"), ("cpu_s", "CPU")):
        pairs = [b[key] / m[key] for m, b in zip(mine, base) if m[key] and b[key]]
        if pairs:
            ratios.append(f"{label} {sum(pairs) / len(pairs):.2f}x ({', '.join(f'{p:.2f}' for p in pairs)})")
    return lines + ["", "baseline / this checkout, mean over the seeds (per seed): " + "; ".join(ratios)]


def recipes_seeds(data: dict[str, Any]) -> list[str]:
    """``bench_quickstart.py --recipe A --recipe B ... --json``: one row per recipe, its seeds' figures joined."""
    lines = ["| recipe | seed | success | mean steps, tuned (all, failures at the limit) | steps / oracle, all episodes "
             "(oracle) | env steps to 95 % test success | train s |", "|---|---|---|---|---|---|---|"]
    for recipe in data["recipes"]:
        runs = [r for r in data["rows"] if r["recipe"] == recipe]

        def joined(fmt, key, runs=runs):
            return " / ".join("-" if r[key] is None else fmt.format(r[key]) for r in runs)

        steps = " / ".join(f"{r['mean_steps']:.2f}" + ("" if r["mean_steps_all"] == r["mean_steps"] else
                                                       f" ({r['mean_steps_all']:.2f})") for r in runs)
        oracle = " / ".join(dict.fromkeys(f"{r['oracle_steps']:.2f}" for r in runs))
        learns = runs[0]["learns"]
        lines.append(f"| `{recipe}` | {' / '.join(str(r['seed']) for r in runs) if learns else '-'} | "
                     f"{joined('{:.0%}', 'success_rate').replace('%', ' %')} | {steps} | "
                     f"{joined('{:.2f}', 'oracle_ratio_all')} ({oracle}) | "
                     f"{joined('{:,}', 'env_steps_to_95') if learns else '(no training)'} | "
                     f"{joined('{:.0f}', 'train_s') if learns else ''} |")
    return lines


def bench_effects(data: dict[str, Any]) -> list[str]:
    """``bench_effects.py --json``: per run, success and mean steps (failures at the limit) with each bench effect."""
    label = {"all (bench-like)": "all", "positioning_error": "positioning error", "drift_mhz": "drift",
             "noise_db": "noise (dB)", "noise_deg": "noise (deg)", "port phase + delay": "port phase + cable delay"}
    names = [label.get(row["bench"], row["bench"]) for row in data["runs"][0]["rows"]]
    lines = ["| quick-start policy | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 1)]
    for run in data["runs"]:
        lines.append(f"| {run['label']} | " + " | ".join(f"{100 * r['success']:.0f} %, {r['steps_all']:.1f}"
                                                         for r in run["rows"]) + " |")
    return lines



def calibration(data: dict[str, Any]) -> list[str]:
    """``calibrate_presets.py --json``: per preset and option, the screw model's calibration figures."""
    options = {"port_coupling_screws": "port screws", "coupling_screws": "coupling screws"}
    lines = ["| preset + option (screws) | resonator sensitivity | worst margin at z* | basin | corners low / high, worst of "
             f"{data['units']} (dB) | random starts, median RL | oracle steps p10 / median / p90 |", "|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        named = [options.get(key, f"{key} = {value}") for key, value in r["options"].items() if value is not False]
        corners = r["corners_db"]
        lines.append(f"| {' + '.join([r['preset'], *named])} ({r['screws']}) | {r['sensitivity']:g} | "
                     f"{r['worst_margin_db']:+.1f} dB | {r['basin']:.2f} | {corners['low']['max']:.2f} / "
                     f"{corners['high']['max']:.2f} | {r['random_start_rl_median_db']:.1f} dB | "
                     f"{' / '.join(str(v) for v in r['oracle_steps'][:3])} |")
    return lines + ["", f"{data['units']} seeded units, {data['starts']} random starts uniform over each screw's travel; "
                        f"{_conditions(data)}."]

def rational_start(data: dict[str, Any]) -> list[str]:
    """``bench_rational_start.py --json``: the design start against the rational start, as the benchmark printed it."""
    load = data["load_average"]
    return ["| start | S11 rms dB (median / p90) | S21 rms dB (median / p90) | Qu (median) | offset MHz (median) "
            "| within 3 x noise | residual (median) | s per file |", "|---|---|---|---|---|---|---|---|",
            *data["lines"], "", data["note"][:1].upper() + data["note"][1:] + ".", "",
            f"{data['files']} files, one torch thread, a 1-minute load average of {load['min']:.1f}-{load['max']:.1f}, "
            + (f"{data['wall_s']:.0f} s" if data["wall_s"] < 120 else f"{data['wall_s'] / 60:.0f} minutes") + " wall."]


_TRANSFER_MAPPINGS = ("linear", "mlp", "fine-tune", "none", "randomized")


def _transfer_cell(values: list[float], digits: int) -> str:
    """The mean over the seeds, with ``(min-max)`` when they differ at this precision (``digits`` 1: ``.0`` dropped)."""
    def fmt(v: float) -> str:
        text = f"{v:.{digits}f}"
        return text[:-2] if digits == 1 and text.endswith(".0") else text

    return _mean_span(values, fmt)


def _transfer_groups(rows: list[dict[str, Any]]) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    """Rows by (source, target, mapping): sources, and each source's targets, in the order run; ``randomized`` last."""
    sources = list(dict.fromkeys(r["source"] for r in rows))
    pairs = list(dict.fromkeys((r["source"], r["target"]) for r in rows))
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in sorted(rows, key=lambda r: (sources.index(r["source"]), r["mapping"] == "randomized",
                                         pairs.index((r["source"], r["target"])), _TRANSFER_MAPPINGS.index(r["mapping"]))):
        groups.setdefault((r["source"], r["target"], r["mapping"]), []).append(r)
    return groups


def _transfer_ks(rows: list[dict[str, Any]]) -> list[int]:
    return sorted({r["k"] for r in rows if r["k"] is not None})


def _transfer_cells(runs: list[dict[str, Any]], ks: list[int], key: str, digits: int) -> list[str]:
    """One cell per k: the rows of that k, or the k-free rows (``none``, ``randomized``) in every column."""
    cells = []
    for k in ks:
        at = [r[key] for r in runs if r["k"] == k] or [r[key] for r in runs if r["k"] is None]
        cells.append(_transfer_cell(at, digits) if at else "-")
    return cells


def _transfer_seeds(data: dict[str, Any]) -> str:
    seeds = [str(s) for s in data["seeds"]]
    return seeds[0] if len(seeds) == 1 else ", ".join(seeds[:-1]) + " and " + seeds[-1]


def transfer(data: dict[str, Any]) -> list[str]:
    """``bench_transfer.py --json``: success % per source, target and mapping, mean (min-max) over the placement seeds."""
    rows, ks = data["rows"], _transfer_ks(data["rows"])
    lines = ["| source | target | mapping | " + " | ".join(f"k = {k}" for k in ks) + " |", "|" + "---|" * (3 + len(ks))]
    for (source, target, mapping), runs in _transfer_groups(rows).items():
        label = "as is (`randomized`)" if mapping == "randomized" else mapping
        lines.append(f"| {source} | {target} | {label} | " + " | ".join(_transfer_cells(runs, ks, "success", 1)) + " |")
    where = {"held-out": "held-out units", "training": "its training unit"}
    own = "; ".join(f"{s['source']} {100 * s['success_rate']:.0f} % ({where.get(s['units'], s['units'])}, mean steps "
                    f"{s['mean_steps_all']:.2f}, after {s['env_steps']:,} training env steps, {s['train_seconds']:.0f} s)"
                    for s in data["sources"])
    label = {s["folder"].replace("DIR/", "R/"): s["source"] for s in data["sources"]}
    rmse: dict[str, list[float]] = {}
    for c in data["commands"]:
        source = re.search(r"transfer\.source=(\S+)", c["command"])
        if source and c["inverse_validation_rmse"] is not None:
            rmse.setdefault(label.get(source[1], source[1]), []).append(c["inverse_validation_rmse"])
    inverse = ", ".join(f"{name} {_span(values, '{:.3f}')}" for name, values in rmse.items())
    load, wall = data["load_average"], data["wall_s"]
    return lines + ["", f"Per cell the % of the {rows[0]['episodes']} test episodes tuned, mean (min-max) over placement "
                        f"seeds {_transfer_seeds(data)}. The sources' own final test ({data['sources'][0]['episodes']} "
                        f"episodes, failures at the limit in the mean steps): {own}. The inverse model's validation "
                        f"RMSE on each source's pairs (screw units): {inverse}.", "",
                    f"{len(data['commands'])} transfer commands, one torch thread, a 1-minute load average of "
                    f"{load['min']:.1f}-{load['max']:.1f}, {wall / 60:.0f} minutes wall " + (
                        "with the sources' training." if all(s["state"] != "reused" for s in data["sources"]) else
                        "with the training of " + (", ".join(s["source"] for s in data["sources"] if s["state"] != "reused")
                                                   or "no source (all reused)") + ".")]


def transfer_steps(data: dict[str, Any]) -> list[str]:
    """``bench_transfer.py --json``: mean steps of the fine-tuned source's mappings, against the oracle's."""
    tuned = [r for r in data["rows"] if r["mapping"] == "fine-tune"]
    source, target = tuned[0]["source"], tuned[0]["target"]
    rows = [r for r in data["rows"] if r["source"] == source and r["target"] == target]
    ks = _transfer_ks(rows)
    label = {"none": "none (the old policy as is)", "fine-tune": "fine-tune (k new-unit steps)"}
    lines = [f"| {source} on {target} | " + " | ".join(f"k = {k}" for k in ks) + " |", "|" + "---|" * (1 + len(ks))]
    groups = _transfer_groups(rows)
    for mapping in ("none", "fine-tune", "linear", "mlp"):
        runs = groups.get((source, target, mapping))
        if runs:
            lines.append(f"| {label.get(mapping, mapping)} | " + " | ".join(_transfer_cells(runs, ks, "mean_steps_all", 2)) + " |")
    oracle = sorted({f"{r['oracle_steps_mean']:.2f}" for r in rows})
    ratios = []
    for mapping in ("none", "fine-tune", "linear", "mlp"):
        runs = groups.get((source, target, mapping))
        if runs:
            per_k = [sum(r["mean_steps_all"] / r["oracle_steps_mean"] for r in at) / len(at)
                     for k in ks for at in [[r for r in runs if r["k"] == k] or [r for r in runs if r["k"] is None]]]
            text = [f"{v:.2f}" for v in per_k]
            ratios.append(f"{mapping} {text[0] if len(set(text)) == 1 else ' / '.join(text)}")
    own = next(s for s in data["sources"] if s["source"] == source)
    return lines + ["", f"Mean steps over the {rows[0]['episodes']} starts (failures at the limit), mean (min-max) over "
                        f"placement seeds {_transfer_seeds(data)}. The oracle from the same starts: {' / '.join(oracle)} "
                        f"moves. Steps / the oracle's, mean over the seeds (k = {' / '.join(map(str, ks))} where they "
                        f"differ): {'; '.join(ratios)}. {source} on its own unit (its final test): "
                        f"{own['mean_steps_all']:.2f} steps."]


def foreign_physics(data: dict[str, Any]) -> list[str]:
    """``bench_foreign_physics.py --json``: each agent on the combline physics, the oracle's row first per start."""
    lines = ["| design, starts | agent | tuned | moves | moves, failures at the budget | / oracle | final RL, median | CPU s |",
             "|---|---|---|---|---|---|---|---|"]
    for row in data["rows"]:
        where = f"{row['design']}, {row['starts'].replace('z*+N', 'z* + N').replace(',', ', ')}"
        if row["agent"].startswith("oracle"):
            lines.append(f"| {where} | {row['agent']} | | {row['moves']:.1f} | | 1 | start {row['start_rl_median_db']:.1f} dB | |")
        elif "failed" in row:
            lines.append(f"| | {row['agent']} | failed: {row['failed']} | | | | | |")
        else:
            moves = "-" if row["moves"] is None else f"{row['moves']:.1f}"
            if row.get("identification_moves"):
                moves += f" + {row['identification_moves']} identification"
            ratio = "-" if row["per_oracle"] is None else f"{row['per_oracle']:.2f}"
            lines.append(f"| | {row['agent']} | {row['tuned']} of {row['units']} | {moves} | {row['moves_all']:.1f} | "
                         f"{ratio} | {row['final_rl_median_db']:.1f} dB | {row['cpu_s']:.0f} |")
    seeds = f"{data['unit_seed0']}-{data['unit_seed0'] + data['units'] - 1}"
    return lines + ["", f"{data['units']} held-out units per design (seeds {seeds}, starts from numpy seed "
                    f"{data.get('start_seed', 7)}), every agent from the same starts "
                    f"(z* + {data['start_sigma']:g} x N(0, 1) screw units, or uniform over the travel), a budget of "
                    f"{data['max_steps']} steps; \"/ oracle\": the mean over tuned units of moves / the oracle's; "
                    + _conditions(data) + "."]


def combline(data: dict[str, Any]) -> list[str]:
    """``bench_combline.py --json``: per combline design its margins, z* spread, corners, random starts and cost."""
    rows = data["rows"]
    first = rows[0]
    lines = [f"| design | screws | margin at mid travel, nominal | margin at z*, {first['units']} units | z* std / max | "
             f"corners low / high, worst RL of {first['corner_units']} units | random starts, median RL | units(8) s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['design']} | {r['screws']} | {r['nominal_margin_db']:+.1f} dB | {r['margin_min_db']:+.1f} to "
                     f"{r['margin_max_db']:+.1f} dB | {r['zstar_std']:.2f} / {r['zstar_max']:.1f} | "
                     f"{r['corners']['low']['max']:.1f} / {r['corners']['high']['max']:.1f} dB | "
                     f"{r['random_start_rl_median_db']:.1f} dB | {r['units8_s']:.1f} |")
    found = "; ".join(f"{r['design']} {r['tuned_found']} of {r['units']}" for r in rows)
    widths = list(first["basin"])
    def shares(basin: dict[str, float]) -> str:
        return " / ".join(f"{basin[h]:.2f}" for h in widths)

    basins = "; ".join(f"{r['design']} {shares(r['basin'])} against {shares(r['coupling_matrix']['basin'])}" for r in rows)
    matrix = "; ".join(f"{r['design']} {r['coupling_matrix']['margin_min_db']:+.1f} to "
                       f"{r['coupling_matrix']['margin_max_db']:+.1f} dB" for r in rows)
    synthesised = ", ".join(f"{r['design']} {r['design_margin_db']:+.1f} dB" for r in rows)
    return lines + ["", f"Units with seeds 0-{first['units'] - 1} (corners and starts: 0-{first['corner_units'] - 1}), "
                        f"float64. Units whose solved z* meets the spec: {found}. {first['starts']} random starts "
                        "uniform over each screw's travel. Passing basin around z* (share of the "
                        f"{first['units']} units x {data['draws']} draws passing at z* + h x uniform(-1, 1) per "
                        f"screw, h = {' / '.join(widths)}), combline against the coupling-matrix preset of the same "
                        f"name and screws: {basins}. The coupling-matrix presets' margin at z*, same seeds: {matrix}. "
                        f"The nominal unit at mid travel as synthesised, before its tuned state is built in: "
                        f"{synthesised}. " + _conditions(data)[:1].upper() + _conditions(data)[1:] + "."]


def _percent_span(shares: list[float]) -> str:
    """``99.7 % (99-100)``: the mean % over the seeds (``.0`` dropped), the seeds' range when they differ."""
    cell = _transfer_cell([100 * v for v in shares], 1)
    mean, _, span = cell.partition(" ")
    return f"{mean} %" + (f" {span}" if span else "")


def surrogate_fidelity(data: dict[str, Any]) -> list[str]:
    """``surrogate_fidelity.py --json``: per N the fit's errors, then training on it, mean (min-max) over the seeds."""
    lines = ["| pairs N | S11 error dB, mean / p95 / worst | worst-RL error dB, p95 | fit s | env steps trained | "
             f"success on surrogate | success on true filter | mean steps on the true filter (failures at "
             f"{data['max_steps']}) |", "|---|---|---|---|---|---|---|---|"]
    for row in data["rows"]:
        fit, runs = row["fit"], row["runs"]
        steps = [r["train"]["env_steps"] for r in runs]
        trained = (f"{data['env_steps']:,} (the budget)" if all(s >= data["env_steps"] for s in steps)
                   else _mean_span(steps, "{:,.0f}"))
        on_truth = _percent_span([r["true"]["success_rate"] for r in runs])
        mean_steps = _mean_span([r["true"]["mean_steps_all"] for r in runs], "{:.1f}")
        if fit is None:
            lines.append(f"| trained on the true filter | - | - | - | {trained} | - | {on_truth} | {mean_steps} |")
            continue
        seconds = f"{fit['seconds']:.0f}" + (" (limit)" if fit["stopped"] == "time_limit" else "")
        on_surrogate = _percent_span([r["trained_on"]["success_rate"] for r in runs])
        lines.append(f"| {row['pairs']} | {fit['s11_db_error_mean']:.3f} / {fit['s11_db_error_p95']:.3f} / "
                     f"{fit['s11_db_error_worst']:.2f} | {fit['worst_return_loss_error_db_p95']:.3f} | {seconds} | "
                     f"{trained} | {on_surrogate} | {on_truth} | {mean_steps} |")
    fitted = [r for r in data["rows"] if r["fit"] is not None]
    margins = "; ".join(f"{r['pairs']} pairs {r['surrogate']['margin_at_tuned_db']:+.1f} / "
                        f"{r['surrogate']['best_margin_near_tuned_db']:+.1f} dB" for r in fitted)
    probe = fitted[0]["surrogate"]
    return lines + ["", f"Mean (min-max) over training seeds {_transfer_seeds(data)}; one fit per N, on the first N of "
                        f"{data['max_pairs']:,} pairs (at most {data['fit_time_limit_s']:g} s). Success: % of the "
                        f"{data['eval_episodes']} seeded test episodes on unit 0 tuned within {data['max_steps']} steps. "
                        f"The margin each surrogate predicts at the unit's tuned screws, and the best over "
                        f"{probe['states']:,} states uniform within +-{probe['reach']:g} screw units of them: {margins}. "
                        + _conditions(data)[:1].upper() + _conditions(data)[1:] + "."]


RENDERERS: dict[str, Callable[[Any], list[str]]] = {"scale": scale, "speed": speed, "dagger-speed": dagger_speed, "robustness": robustness, "identify-population": identify_population,
                                                     "quickstart": quickstart, "quickstart-seeds": quickstart_seeds,
                                                     "diagnosis-extraction": diagnosis_extraction,
                                                     "diagnosis-tuner": diagnosis_tuner, "diagnosis-em": diagnosis_em, "diagnosis-em-time": diagnosis_em_time,
                                                     "em-population": em_population, "view": view, "identify": identify,
                                                     "identify-tune": identify_tune,
                                                     "recipes-seeds": recipes_seeds, "bench-effects": bench_effects,
                                                     "rational-start": rational_start,
                                                     "calibration": calibration, "foreign-physics": foreign_physics,
                                                     "transfer": transfer, "transfer-steps": transfer_steps,
                                                     "combline": combline, "surrogate-fidelity": surrogate_fidelity}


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
