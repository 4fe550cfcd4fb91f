"""``tunekit identify RECIPE --bench BENCH.toml --out twin.toml``: a twin of the unit on a bench."""

from __future__ import annotations

import click


@click.command(name="identify")
@click.argument("recipe", type=click.Path(dir_okay=False, exists=True))
@click.argument("overrides", nargs=-1)
@click.option("--bench", "bench_path", type=click.Path(dir_okay=False, exists=True),
              help="the bench file ([hardware] kind = \"bench\"): poke the unit on it")
@click.option("--journal", "journals", multiple=True, type=click.Path(file_okay=False, exists=True),
              help="instead of --bench: identify from the measurements of an earlier journal (no move); repeated, "
                   "one journal per unit, the twin's spreads are measured over the units")
@click.option("--out", required=True, type=click.Path(dir_okay=False),
              help="the twin recipe to write (its report goes beside it as .json, the bench journal as .journal/)")
@click.option("--step", type=click.FloatRange(min=0, min_open=True, max=1), default=0.25, show_default=True,
              help="poke size, normalised screw units: each screw goes to +-step and +-2 step")
@click.option("--held-out", type=click.IntRange(1, 64), default=3, show_default=True,
              help="joint pokes measured for validation only")
@click.option("--dispersion", is_flag=True, help="fit the couplings' slope across the band")
@click.option("--coupling", "couplings", multiple=True, metavar="I-J",
              help="a coupling the design lacks to fit too (a parasitic), e.g. 1-3; repeatable")
@click.option("--max-error-db", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
              help="largest rms |S11| error (dB) of the twin on any poke for it to be written")
@click.option("--model-tolerance", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="what a coupling matrix may leave unexplained per point, linear |dS| (a real filter: a few 1e-3)")
@click.option("--seed", default=0, show_default=True, help="seed of the held-out pokes")
def identify_command(recipe, overrides, bench_path, journals, out, step, held_out, dispersion, couplings, max_error_db,
                     model_tolerance, seed):
    """Poke every screw of the unit on the bench, fit its screw model, Qu, fixture and dispersion, and write a
    twin recipe (the recipe with the identified [filter]) that tunekit run and tunekit apply use.

    Refuses a poke plan beyond the soft limits, names a screw with no effect and a fit that does not
    explain the pokes (no twin written then). Exit 0: twin written; 2: invalid input or plan; 1: a fault or
    an identification that failed.
    """
    import torch

    from tunekit.commands.shared import console, err_console
    from tunekit.procedures.identification import IdentifySettings, identify

    torch.set_num_threads(max(1, min(4, torch.get_num_threads())))
    settings = IdentifySettings(step=step, held_out=held_out, dispersion=dispersion, couplings=list(couplings),
                                max_s11_error_db=max_error_db, model_tolerance=model_tolerance, seed=seed)
    source = f"--bench {bench_path}" if bench_path else " ".join(f"--journal {j}" for j in journals)
    err_console.print(f"identifying the unit{'s' if len(journals) > 1 else ''} ({source}) against {recipe} ...",
                      highlight=False)
    result = identify(recipe, out, bench_path=bench_path, journal=list(journals) or None, settings=settings,
                      overrides=overrides, console=err_console)
    r = result.report
    console.print(f"twin written: {out}   (report {r.get('twin', out)} -> .json)", highlight=False)
    console.print(f"  measurements {r['measurements']} ({r['held_out_measurements']} held out), moves {r.get('moves', 0)}",
                  highlight=False)
    console.print(f"  S11 error of the twin: held-out {r['held_out_s11_rms_error_db']:.3f} dB rms "
                  f"({r['held_out_s11_max_error_db']:.3f} dB at worst), fit poses {r['fit_s11_rms_error_db']:.3f} dB rms",
                  highlight=False)
    console.print(f"  Qu {', '.join(f'{q:.0f}' for q in r['q_unloaded'])}; port phase "
                  f"{r['port_phase_deg'][0]:+.2f} / {r['port_phase_deg'][1]:+.2f} deg, delay "
                  f"{r['cable_delay_ns'][0] * 1e3:+.1f} / {r['cable_delay_ns'][1] * 1e3:+.1f} ps"
                  + (f"; dispersion slope {r['dispersion_slope']:+.4f}" if r.get("dispersion_slope") is not None else ""),
                  highlight=False)
    if r.get("spreads"):
        console.print(f"  {r['units']} units; spreads: " + ", ".join(
            f"{name} {value:g} ({r['spread_sources'][name].split(' (')[0]})" for name, value in r["spreads"].items()
            if value is not None), highlight=False)
    if r.get("curvature_limited"):
        console.print(f"  [yellow]note:[/] curvature cut to keep the screws monotonic: {', '.join(r['curvature_limited'])}",
                      highlight=False)
