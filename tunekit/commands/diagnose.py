"""``tunekit diagnose SWEEP... RECIPE``: the coupling matrix behind measured sweeps, beside the design.

The work is ``tunekit.filters.diagnose``; this module only parses the command line (no torch at import).
A sweep argument is a Touchstone file or a folder of them; several are fitted in batches, each on its
own (no file's fit or verdict depends on another's). The recipe's ``[diagnosis]`` table
(``DiagnosisSettings``) holds the filter's defaults; every flag overrides its key.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import click

from tunekit.errors import TunekitError

SWEEP_SUFFIXES = (".s2p", ".s1p")
#: sweeps fitted together (one batched LM)
BATCH = 16


def split_arguments(arguments: tuple[str, ...]) -> tuple[list[str], str, list[str]]:
    """``(sweeps, recipe, overrides)``: the recipe is the first ``.toml`` argument, the sweeps come
    before it, the overrides (``key=value``) after it."""
    recipes = [k for k, a in enumerate(arguments) if a.endswith(".toml")]
    if not recipes:
        raise click.UsageError("give the sweeps, then the recipe (a .toml file): tunekit diagnose SWEEP.s2p... RECIPE.toml")
    k = recipes[0]
    if k == 0:
        raise click.UsageError("give at least one sweep (a .s2p/.s1p file or a folder of them) before the recipe")
    return list(arguments[:k]), arguments[k], list(arguments[k + 1 :])


def sweep_files(arguments: list[str]) -> list[Path]:
    """Every sweep named: files as given, folders expanded to their Touchstone files (sorted)."""
    files: list[Path] = []
    for argument in arguments:
        path = Path(argument)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix.lower() in SWEEP_SUFFIXES and p.is_file())
            if not found:
                raise TunekitError(f"folder {argument!r} holds no Touchstone sweep ({', '.join(SWEEP_SUFFIXES)})")
            files += found
        else:
            files.append(path)
    return files


@click.command(name="diagnose", context_settings={"ignore_unknown_options": False})
@click.argument("arguments", nargs=-1, required=True, metavar="SWEEP... RECIPE [KEY=VALUE...]")
@click.option("--json", "as_json", is_flag=True, help="print the diagnosis as JSON (a list for several sweeps)")
@click.option("--out", "out", type=click.Path(), help="plot measured against model: a .png/.pdf/.svg file for one sweep, "
              "a folder (one .png per sweep) for several")
@click.option("--noise-db", type=click.FloatRange(min=0), help="trace noise of |S|, dB (0: EM-simulated data)")
@click.option("--noise-deg", type=click.FloatRange(min=0), help="trace noise of the phase, degrees")
@click.option("--floor-db", type=float, help="noise floor, dB")
@click.option("--model-tolerance", type=click.FloatRange(min=0, max=0.5),
              help="what the model may leave unexplained per point, linear |dS| (a few 1e-3 for EM or real filters)")
@click.option("--per-resonator-q/--one-q", "per_resonator_q", default=None, help="fit one Qu per resonator")
@click.option("--couplings", default=None, help="couplings to fit beyond the design's, e.g. 2-11,3-10,S-L")
@click.option("--dispersion/--no-dispersion", default=None, help="couplings vary linearly across the band")
@click.option("--cutoff-mhz", type=click.FloatRange(min=0, min_open=True), help="waveguide cutoff of the frequency mapping, MHz")
@click.option("--window", "window", help="fit and judge only LOW,HIGH MHz")
@click.option("--ports", type=click.Choice(["11,21,22", "11,21", "11"]), help="S-parameters to fit (11,21: ignore S22)")
@click.option("--start", type=click.Choice(["design", "rational", "both"]), help="where each fit starts")
@click.option("--restarts", type=click.IntRange(0, 64), help="random restarts of a fit that is not reliable")
def diagnose_command(arguments, as_json, out, noise_db, noise_deg, floor_db, model_tolerance, per_resonator_q, couplings,
                     dispersion, cutoff_mhz, window, ports, start, restarts):
    """Extract the coupling matrix of each SWEEP (Touchstone files or folders of them) for the filter
    of RECIPE; compare it with the design and suggest screw moves. Exit 1 when a sweep has no reliable
    fit (the model does not explain it)."""
    from rich.console import Console
    from rich.table import Table

    from tunekit.commands.shared import load_command_recipe
    from tunekit.filters.diagnose import (
        NoReliableFitError, diagnose, model_sweep, plot_fit, print_diagnosis, read_touchstone, require_coupling_model,
    )
    from tunekit.settings import DiagnosisSettings

    sweeps, recipe, overrides = split_arguments(arguments)
    files = sweep_files(sweeps)
    loaded = load_command_recipe(recipe, overrides)
    model = require_coupling_model(loaded.build("filter", device="cpu"), f"recipe {recipe!r}")
    base = loaded.settings.get("diagnosis") or DiagnosisSettings()
    changes = {k: v for k, v in dict(noise_db=noise_db, noise_deg=noise_deg, floor_db=floor_db, model_tolerance=model_tolerance,
                                     per_resonator_q=per_resonator_q, dispersion=dispersion, cutoff_mhz=cutoff_mhz, ports=ports,
                                     start=start, restarts=restarts).items() if v is not None}
    if couplings is not None:
        changes["couplings"] = [c for c in couplings.split(",") if c.strip()]
    if window is not None:
        try:
            low, high = (float(v) for v in window.split(","))
        except ValueError:
            raise TunekitError(f"--window {window!r}: give LOW,HIGH in MHz, e.g. --window 12680,12780") from None
        if not high > low:
            raise TunekitError(f"--window {window!r}: HIGH must exceed LOW")
        changes["fit_window_mhz"] = (low, high)
    try:
        settings = DiagnosisSettings(**{**base.model_dump(), **changes})
    except Exception as exc:
        raise TunekitError(f"diagnosis settings: {exc}") from None
    single = len(files) == 1
    if out is not None:
        if single and Path(out).suffix.lower() not in (".png", ".pdf", ".svg"):
            raise TunekitError(f"--out {out!r}: unknown plot type; use .png, .pdf or .svg")
        if not single and Path(out).suffix:
            raise TunekitError(f"--out {out!r}: with {len(files)} sweeps --out is a folder (one .png per sweep)")

    started = time.perf_counter()
    results, timings = [], []
    for group in _groups(files, read_touchstone):
        for k in range(0, len(group), BATCH):
            chunk = group[k : k + BATCH]
            t0 = time.perf_counter()
            sweep = _stack([s for _, s in chunk])
            names = [str(p) for p, _ in chunk]
            diagnoses, extraction = diagnose(model, sweep, settings=settings, where=names[0] if len(names) == 1 else
                                             f"sweeps {names[0]!r} .. {names[-1]!r}")
            seconds = (time.perf_counter() - t0) / len(chunk)
            if out is not None:
                fitted = model_sweep(extraction, sweep, (model.plan.f1_mhz, model.plan.f2_mhz))
                for row, (path, result) in enumerate(zip(names, diagnoses)):
                    target = Path(out) if single else Path(out) / (Path(path).stem + ".png")
                    target.parent.mkdir(parents=True, exist_ok=True)
                    verdict = "fit" if result.reliable else "NO RELIABLE FIT"
                    plot_fit(_row(sweep, row), _row(fitted, row), model.spec, target,
                             title=f"{Path(path).name}: {verdict}, S11 rms {result.s11_rms_db:.2f} dB, residual "
                             f"{result.residual_noise_units:.1f}")
            results += list(zip(names, diagnoses))
            timings += [seconds] * len(chunk)
    total = time.perf_counter() - started
    console = Console()
    if as_json:
        payload = [{"sweep": name, "seconds": t, **d.to_dict()} for (name, d), t in zip(results, timings)]
        click.echo(json.dumps(payload[0] if single else payload, indent=1))
    elif single:
        print_diagnosis(console, results[0][1], model, results[0][0], Table)
    else:
        _print_batch(console, results, timings, total, Table)
    failed = [name for name, d in results if not d.reliable]
    if failed:
        first = dict(results)[failed[0]]
        raise NoReliableFitError(
            f"{len(failed)} of {len(results)} sweep(s) have no reliable fit (first: {failed[0]!r}: {first.verdict}; S11 rms "
            f"{first.s11_rms_db:.3g} dB). Their matrices do not explain the sweeps: the topology may miss a coupling "
            "(--couplings), the model may need dispersion (--dispersion, --cutoff-mhz) or a narrower band (--window), the "
            "sweep may hold spurious modes, or it is from another filter")


def _groups(files: list[Path], read):
    """The sweeps read and grouped by frequency grid (a batch shares one grid)."""
    groups: dict[tuple, list] = {}
    for path in files:
        sweep = read(path)
        f = sweep.frequencies_mhz
        key = (int(f.numel()), round(float(f[0]), 6), round(float(f[-1]), 6), sweep.s21 is None)
        groups.setdefault(key, []).append((path, sweep))
    return list(groups.values())


def _stack(sweeps):
    import torch

    from tunekit.filters.base import Sweep

    cat = lambda name: None if getattr(sweeps[0], name) is None else torch.cat([getattr(s, name) for s in sweeps])  # noqa: E731
    return Sweep(sweeps[0].frequencies_mhz, cat("s11"), cat("s21"), cat("s22"))


def _row(sweep, k: int):
    from tunekit.filters.base import Sweep

    pick = lambda z: None if z is None else z[k : k + 1]  # noqa: E731
    return Sweep(sweep.frequencies_mhz, pick(sweep.s11), pick(sweep.s21), pick(sweep.s22))


def _print_batch(console, results, timings, total: float, table_class) -> None:
    table = table_class(title=f"{len(results)} sweeps, {total:.1f} s ({total / len(results):.2f} s per sweep)")
    for column in ("sweep", "verdict", "residual", "S11 rms dB", "S21 rms dB", "Qu", "offset MHz", "start"):
        table.add_column(column, justify="left" if column in ("sweep", "verdict", "start") else "right")
    for (name, d), _ in zip(results, timings):
        q = sum(d.q_unloaded) / len(d.q_unloaded)
        table.add_row(Path(name).name, "reliable" if d.reliable else "NO RELIABLE FIT", f"{d.residual_noise_units:.2f}",
                      f"{d.s11_rms_db:.3f}", "-" if d.s21_rms_db is None else f"{d.s21_rms_db:.3f}", f"{q:.0f}",
                      f"{d.frequency_offset_mhz:+.2f}", d.start)
    console.print(table)
    reliable = sum(d.reliable for _, d in results)
    console.print(f"{reliable} of {len(results)} reliable", highlight=False)
