"""``tunekit response``: the simulated response of a recipe's filter, as Touchstone or a plot."""

from __future__ import annotations

from pathlib import Path

import click

from tunekit.errors import TunekitError

PLOT_SUFFIXES = (".png", ".pdf", ".svg")
TOUCHSTONE_SUFFIXES = (".s2p", ".s1p")


@click.command(name="response")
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

    from tunekit.commands.shared import load_command_recipe
    from tunekit.filters.commands import response_of_recipe
    from tunekit.filters.export import plot_response, write_touchstone

    for out in outs:
        if Path(out).suffix.lower() not in PLOT_SUFFIXES + TOUCHSTONE_SUFFIXES:
            raise TunekitError(
                f"--out {out!r}: unknown file type; use .s2p (Touchstone) or .png, .pdf, .svg (plot)"
            )
    loaded = load_command_recipe(recipe, overrides)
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
