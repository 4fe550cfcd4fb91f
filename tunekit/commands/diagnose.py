"""``tunekit diagnose SWEEP.s2p RECIPE``: the coupling matrix behind a measured sweep, beside the design.

The work is ``tunekit.filters.diagnose``; this module only parses the command line (no torch at import).
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from tunekit.errors import TunekitError


@click.command(name="diagnose")
@click.argument("sweep", type=click.Path(dir_okay=False))
@click.argument("recipe", type=click.Path(dir_okay=False))
@click.argument("overrides", nargs=-1)
@click.option("--json", "as_json", is_flag=True, help="print the diagnosis as JSON")
@click.option("--out", "out", type=click.Path(dir_okay=False), help="plot measured against model (.png/.pdf/.svg)")
@click.option("--noise-db", default=0.05, show_default=True, type=click.FloatRange(min=0, min_open=True),
              help="trace noise of |S|, dB")
@click.option("--noise-deg", default=0.5, show_default=True, type=click.FloatRange(min=0, min_open=True),
              help="trace noise of the phase, degrees")
@click.option("--floor-db", default=-70.0, show_default=True, type=float, help="noise floor, dB")
@click.option("--per-resonator-q", is_flag=True, help="fit one Qu per resonator")
@click.option("--couplings", default=None, help="extra couplings to fit, e.g. 2-11,3-10 (rows 0 = S .. N+1 = L)")
def diagnose_command(sweep, recipe, overrides, as_json, out, noise_db, noise_deg, floor_db, per_resonator_q, couplings):
    """Extract the coupling matrix of SWEEP (2-port Touchstone) for the filter of RECIPE; compare it
    with the design and suggest screw moves. Exit 1 when no reliable fit explains the sweep."""
    from rich.console import Console
    from rich.table import Table

    from tunekit.cli import load_command_recipe
    from tunekit.filters.diagnose import (
        NoReliableFitError, diagnose, model_sweep, parse_couplings, plot_fit, print_diagnosis, read_touchstone,
        require_coupling_model,
    )
    from tunekit.filters.extraction import NoiseModel

    if out is not None and Path(out).suffix.lower() not in (".png", ".pdf", ".svg"):
        raise TunekitError(f"--out {out!r}: unknown plot type; use .png, .pdf or .svg")
    loaded = load_command_recipe(recipe, overrides)
    model = require_coupling_model(loaded.build("filter", device="cpu"), f"recipe {recipe!r}")
    measured = read_touchstone(sweep)
    extra = parse_couplings(couplings, model.design.shape[0])
    noise = NoiseModel(noise_db, noise_deg, floor_db)
    (result,), extraction = diagnose(model, measured, noise=noise, per_resonator_q=per_resonator_q,
                                     extra_couplings=extra, where=f"sweep {sweep!r}")
    if out is not None:
        fitted = model_sweep(extraction, measured, (model.plan.f1_mhz, model.plan.f2_mhz))
        verdict = "fit" if result.reliable else "NO RELIABLE FIT"
        plot_fit(measured, fitted, model.spec, out, title=f"{Path(sweep).name}: {verdict}, "
                 f"rms {result.fit_error_db:.2f} dB, residual {result.residual_noise_units:.1f} x noise")
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=1))
    else:
        print_diagnosis(Console(), result, model, sweep, Table)
    if not result.reliable:
        raise NoReliableFitError(
            f"sweep {sweep!r}: no reliable fit; the extracted model leaves a residual of {result.residual_noise_units:.3g} "
            f"x the trace noise ({noise_db:g} dB / {noise_deg:g} deg; threshold 3), rms {result.fit_error_db:.3g} dB, "
            f"worst {result.worst_error_db:.3g} dB. The matrix above does not explain the sweep: the topology may miss a "
            "coupling (--couplings), the sweep may hold spurious modes, or the unit is too far from the design"
        )
