"""``tunekit response``: the simulated response of a recipe's filter, as Touchstone or a plot.

Registered through the ``register_commands`` hook of ``tunekit.filters``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import click
import torch

from tunekit.errors import TunekitError

PLOT_SUFFIXES = (".png", ".pdf", ".svg")
TOUCHSTONE_SUFFIXES = (".s2p", ".s1p")


def read_screws(text_or_path: str, names: list[str]) -> list[float]:
    """Screw positions from a file: a JSON list, a JSON object ``{name: position}``, or numbers
    separated by commas or white space, one per screw in the model's order."""
    path = Path(text_or_path)
    if not path.is_file():
        raise TunekitError(
            f"--screws {text_or_path!r}: not 'tuned', 'random' or an existing file; a file holds "
            f"{len(names)} positions ({', '.join(names)}) as a JSON list, a JSON object or plain numbers"
        )
    text = path.read_text(encoding="utf-8").strip()
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        try:
            data = [float(x) for x in re.split(r"[,\s]+", text) if x]
        except ValueError:
            data = None
    if isinstance(data, int | float):
        data = [data]
    if isinstance(data, dict):
        unknown = sorted(set(data) - set(names))
        missing = [n for n in names if n not in data]
        if unknown or missing:
            raise TunekitError(
                f"{path}: screw names must be exactly {', '.join(names)}"
                + (f"; unknown: {', '.join(unknown)}" if unknown else "")
                + (f"; missing: {', '.join(missing)}" if missing else "")
            )
        data = [data[n] for n in names]
    if not isinstance(data, list) or len(data) != len(names) or not all(isinstance(x, int | float) for x in data):
        raise TunekitError(f"{path}: expected {len(names)} numbers, one per screw ({', '.join(names)})")
    return [float(x) for x in data]


def response_of_recipe(recipe, screws: str = "tuned", unit: int | None = None, device: str = "cpu"):
    """``(model, units, positions (1, m), sweep)`` of the recipe's filter at the chosen screws, in
    float64 (the files written from it carry exact frequencies and conserve power to ~1e-15)."""
    model = recipe.build("filter", device=device, dtype="float64")
    seed = recipe.env.unit_seed if unit is None else unit
    units = model.units(torch.tensor([seed], dtype=torch.int64))
    if screws == "tuned":
        positions = model.tuned_screws(units)
        if positions is None:
            raise TunekitError(
                f"filter {recipe.component('filter').component.name!r} does not know its tuned screw "
                "positions; use --screws random or --screws FILE"
            )
    elif screws == "random":
        generator = torch.Generator().manual_seed(int(recipe.seed))
        u = torch.rand(1, model.num_screws, generator=generator, dtype=torch.float64)
        low, high = model.screw_low.double().cpu(), model.screw_high.double().cpu()
        positions = (low + u * (high - low)).to(model.dtype).to(model.device)
    else:
        values = read_screws(screws, list(model.screw_names))
        positions = torch.tensor([values], dtype=model.dtype, device=model.device)
    return model, units, positions, model.measure(positions, units)


def add_commands(cli) -> None:
    @cli.command(name="response")
    @click.argument("recipe", type=click.Path(dir_okay=False))
    @click.argument("overrides", nargs=-1)
    @click.option("--screws", default="tuned", show_default=True,
                  help="screw positions: tuned (the unit's z*), random (seeded by the recipe's seed) or a FILE")
    @click.option("--unit", type=int, help="unit (individual) seed; default the recipe's env.unit_seed")
    @click.option("--out", "outs", multiple=True, type=click.Path(dir_okay=False),
                  help="write FILE.s2p (Touchstone) or FILE.png/.pdf/.svg (plot with the spec mask); repeatable")
    def response_command(recipe, overrides, screws, unit, outs):
        """Simulate the filter of RECIPE at some screw positions; print the spec check, write files."""
        from rich.console import Console
        from rich.table import Table

        from tunekit.cli import _load
        from tunekit.filters.export import plot_response, write_touchstone

        for out in outs:
            if Path(out).suffix.lower() not in PLOT_SUFFIXES + TOUCHSTONE_SUFFIXES:
                raise TunekitError(
                    f"--out {out!r}: unknown file type; use .s2p (Touchstone) or .png, .pdf, .svg (plot)"
                )
        loaded = _load(recipe, overrides)
        model, units, positions, sweep = response_of_recipe(loaded, screws, unit)
        spec = model.spec
        margin = float(spec.margin_db(sweep)[0])
        seed = str(int(units["seed"][0])) if "seed" in units.keys() else "-"
        console = Console()
        table = Table(title=f"{loaded.name}: filter {loaded.component('filter').component.name}", show_header=False)
        table.add_row("unit seed", seed)
        table.add_row("screws", ", ".join(f"{n}={v:+.3f}" for n, v in zip(model.screw_names, positions[0].tolist())))
        table.add_row("passband", f"{spec.passband_mhz[0]:g}-{spec.passband_mhz[1]:g} MHz")
        table.add_row("worst return loss", f"{float(spec.worst_return_loss_db(sweep)[0]):.2f} dB (spec {spec.return_loss_db:g} dB)")
        table.add_row("spec margin", f"{margin:+.2f} dB: {'passes' if margin >= 0 else 'fails'}")
        console.print(table)
        for out in outs:
            if Path(out).suffix.lower() in TOUCHSTONE_SUFFIXES:
                written = write_touchstone(sweep, out, name=loaded.name)
            else:
                written = plot_response(sweep, spec, out, title=f"{loaded.name}, unit {seed}, screws {screws}")
            console.print(f"written: {written}")
