"""Commands: ``tunekit bench serve``, ``tunekit bench journal-to-dataset``, ``tunekit apply``."""

from __future__ import annotations

import click

from tunekit.commands.view import view_options


@click.group(name="bench")
def bench_group():
    """Hardware benches: the loopback simulator, journals."""


@bench_group.command(name="serve")
@click.option("--physics", default="coupling-matrix", show_default=True, metavar="KIND",
              help="filter model that simulates the unit: coupling-matrix, or combline (the second physics: a circuit of "
              "TEM rods and capacitive screws, docs/physics.md), or any registered filter kind")
@click.option("--preset", default=None, help="design of the simulated filter (default: easy-2 for coupling-matrix, the "
              "model's own default otherwise; combline: paper-4, chebyshev-6, cavity-12)")
@click.option("--option", "options", multiple=True, metavar="KEY=VALUE",
              help="a parameter of the filter model besides the preset, value in TOML syntax (coupling_screws=true); repeatable")
@click.option("--robot-layout", type=click.Choice(["auto", "single", "controllers", "gantry"]), default="auto",
              show_default=True, help="one GRBL robot (at most 6 screws), several of 6 axes each, or one gantry with one "
              "screwdriver; auto: single up to 6 screws, controllers above")
@click.option("--unit-seed", default=0, show_default=True, help="which unit of the filter sits on the bench")
@click.option("--start-seed", default=0, show_default=True, help="seed of the random screw positions at power-up")
@click.option("--persona", type=click.Choice(["rohde-schwarz", "keysight-ena", "keysight-pna"]), default="rohde-schwarz",
              show_default=True, help="which VNA the server claims to be (all dialects are understood)")
@click.option("--vna-port", default=0, show_default=True, help="VNA port on 127.0.0.1 (0: a free one)")
@click.option("--robot-port", default=0, show_default=True,
              help="robot port on 127.0.0.1 (0: a free one); several controllers take this port and the ones after it")
@click.option("--handler-port", default=0, show_default=True, help="unit handler port on 127.0.0.1 (0: a free one)")
@click.option("--sweep-time", "sweep_time_s", default=0.0, show_default=True, help="simulated sweep time, seconds")
@click.option("--lifetime", "lifetime_s", default=3600.0, show_default=True, help="stop by itself after this many seconds")
@click.option("--write", "write_path", type=click.Path(dir_okay=False), help="also write the bench TOML to this file")
def serve(physics, preset, options, robot_layout, unit_seed, start_seed, persona, vna_port, robot_port, handler_port,
          sweep_time_s, lifetime_s, write_path):
    """Run the loopback bench (a SCPI VNA and GRBL robots on 127.0.0.1) until Ctrl-C."""
    import torch

    from tunekit.commands.shared import console
    from tunekit.hardware.loopback import LoopbackBench

    torch.set_num_threads(1)  # one small sweep per request: threads only add contention
    loop = LoopbackBench(physics=physics, preset=preset, filter_options=parse_options(options), unit_seed=unit_seed,
                         start_seed=start_seed, persona=persona, vna_port=vna_port, robot_port=robot_port, sweep_time_s=sweep_time_s,
                         lifetime_s=lifetime_s, robot_layout=robot_layout, handler_port=handler_port)
    with loop:
        shown = preset or ("easy-2" if physics == "coupling-matrix" else "")
        what = " ".join([*([] if physics == "coupling-matrix" else [physics]), *([shown] if shown else []), *options])
        header = f"# tunekit apply RUN_DIR --bench bench.toml   (loopback bench, unit {unit_seed} of {what})\n"
        if loop.robot_layout == "gantry":
            header += ("# the gantry counts its screws from start_positions (the unit as served); a second apply on the same\n"
                       "# server needs them updated, or --resume of the first\n")
        toml = header + loop.bench_toml()
        if write_path:
            with open(write_path, "w", encoding="utf-8") as handle:
                handle.write(toml)
        console.print(f"loopback VNA   ({persona}): TCPIP::{loop.host}::{loop.vna.port}::SOCKET", highlight=False)
        if loop.robot_layout == "gantry":
            console.print(f"loopback robot (GRBL gantry, X Y Z A, one screwdriver): {loop.robot_url(0)}", highlight=False)
        for k, group in enumerate(loop.groups if loop.robot_layout != "gantry" else []):
            names = [loop.model.screw_names[i] for i in group]
            label = "" if len(loop.robots) == 1 else f" {k + 1}/{len(loop.robots)}"
            console.print(f"loopback robot{label} (GRBL {loop.robots[k].axes}): {loop.robot_url(k)}   screws "
                          f"{', '.join(names)}", highlight=False)
        console.print(f"loopback unit handler: {loop.handler_url()}   (a production run: tunekit apply RUN_DIR --bench "
                      f"BENCH.toml --units N --handler {loop.handler_url()}; each serial mounts another unit)", highlight=False)
        console.print(f"unit {unit_seed} of {what!r}, screws {', '.join(loop.model.screw_names)} at "
                      f"{', '.join(f'{v:+.3f}' for v in loop.start_positions)}", highlight=False)
        console.print("bench TOML" + (f" (written to {write_path})" if write_path else "") + ":", highlight=False)
        click.echo(toml)
        console.print(f"serving until Ctrl-C (or {lifetime_s:g} s)", highlight=False)
        try:
            loop.vna.wait()
        except KeyboardInterrupt:
            pass


def parse_options(options) -> dict:
    """``("coupling_screws=true", "q_unloaded=3000")`` -> ``{"coupling_screws": True, "q_unloaded": 3000}`` (TOML values, bare words strings)."""
    import tomllib

    parsed = {}
    for option in options:
        key, sep, raw = option.partition("=")
        if not sep or not key.strip().isidentifier():
            raise click.BadParameter(f"{option!r} is not KEY=VALUE (e.g. coupling_screws=true)", param_hint="--option")
        try:
            parsed[key.strip()] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            parsed[key.strip()] = raw.strip()
    return parsed


@bench_group.command(name="journal-to-dataset")
@click.argument("journal", type=click.Path(file_okay=False, exists=True))
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="the tunekit data set (.h5) to write")
def journal_to_dataset(journal, out):
    """Turn a bench JOURNAL folder into a tunekit data set (one pair per measured position)."""
    from tunekit.commands.shared import console
    from tunekit.hardware.journal import journal_dataset

    data = journal_dataset(journal, out)
    console.print(f"{data.num_pairs} pairs ({data.num_screws} screws, {data.num_points} points) written to {out}")


@bench_group.command(name="fixture")
@click.option("--bench", "bench_path", required=True, type=click.Path(dir_okay=False, exists=True),
              help="bench file: a TOML with a [hardware] table of kind 'bench'")
@click.option("--standard", type=click.Choice(["open", "short"]), default="open", show_default=True,
              help="the calibration standard connected at the filter's port 1 in place of the filter")
@click.option("--standard-delay-ps", default=0.0, show_default=True, help="the standard's own offset delay, ps")
@click.option("--start-mhz", type=float, help="sweep start, MHz (default the bench file's, else the VNA's)")
@click.option("--stop-mhz", type=float, help="sweep stop, MHz")
@click.option("--points", type=click.IntRange(min=2), help="sweep points")
def fixture_command(bench_path, standard, standard_delay_ps, start_mhz, stop_mhz, points):
    """Measure the fixture at port 1 (phase loading and delay) with a calibration standard.

    Prints the [hardware.fixture] table to put in the bench file; tunekit apply compares it with
    the fixture a phase-reading policy trained behind. Nothing moves.
    """
    from tunekit.commands.shared import console
    from tunekit.procedures.apply import load_bench
    from tunekit.hardware.fixture import measure_fixture

    bench = load_bench(bench_path, dry_run=True)
    if hasattr(bench.vna, "use_grid") and None not in (start_mhz, stop_mhz, points):
        bench.vna.start_mhz, bench.vna.stop_mhz, bench.vna.points = start_mhz, stop_mhz, points
    bench.connect()
    try:
        fit = measure_fixture(bench, standard, standard_delay_ps)
    finally:
        bench.close()
    console.print(f"{standard} at port 1: phase loading {fit['port_phase_deg']:+.2f} deg, delay "
                  f"{fit['cable_delay_ns'] * 1e3:+.1f} ps (fit residual {fit['residual_deg']:.2f} deg rms, |S11| >= "
                  f"{fit['min_reflection']:.3f})", highlight=False)
    click.echo("[hardware.fixture]")
    click.echo(f"port_phase_deg = {fit['port_phase_deg']:.3f}")
    click.echo(f"cable_delay_ns = {fit['cable_delay_ns']:.6f}")
    click.echo(f"source = \"{fit['source']}\"")


@click.command(name="apply")
@click.argument("run_dir", type=click.Path(file_okay=False, exists=True))
@click.argument("overrides", nargs=-1)
@click.option("--bench", "bench_path", required=True, type=click.Path(dir_okay=False),
              help="bench file: a TOML with a [hardware] table of kind 'bench' (see tunekit bench serve)")
@click.option("--transfer", "transfer_dir", type=click.Path(file_okay=False, exists=True),
              help="a tunekit transfer run folder made from RUN_DIR: act through its inverse model and mapping")
@click.option("--mapping", help="which mapping of --transfer (e.g. linear-1000; default the one fitted on the most pairs)")
@click.option("--out", type=click.Path(file_okay=False), help="output folder (default RUN_DIR/apply/<timestamp>)")
@click.option("--steps", "max_steps", type=click.IntRange(min=1), help="step budget (default [eval].max_steps or [env].max_steps)")
@click.option("--dry-run", is_flag=True, help="print and journal the moves, send none to the robot")
@click.option("--resume", is_flag=True, help="continue the interrupted or failed apply in --out")
@click.option("--margin-db", type=click.FloatRange(0, 20), default=0.5, show_default=True,
              help="guard band: tune until the spec is met with this much to spare, dB")
@click.option("--accept-fixture", is_flag=True,
              help="tune even when the bench's fixture turns the S11 phase further than a phase-reading policy tolerates")
@click.option("--units", type=click.IntRange(min=1), help="production run: tune this many units one after the other")
@click.option("--serials", help="production run: the units' serial numbers, comma-separated (A1,A2,A3)")
@click.option("--serial-prompt", is_flag=True, help="production run: ask each unit's serial (an empty answer ends the batch)")
@click.option("--handler", "handler_url", help="production run: the unit handler that mounts each unit, socket://host:port "
              "(tunekit bench serve prints the loopback's); default: the operator, at a prompt")
@view_options
def apply_command(run_dir, overrides, bench_path, transfer_dir, mapping, out, max_steps, dry_run, resume, margin_db,
                  accept_fixture, units, serials, serial_prompt, handler_url, view, view_host, view_port):
    """Tune one unit on a bench with the policy trained in RUN_DIR; with --units, --serials or
    --serial-prompt, a production run: unit after unit, one record each and report.html.

    OVERRIDES are dotted key=value changes to the bench file (hardware.max_move=0.1).
    Stops when the spec is met with the guard band (--margin-db) or the step budget ends; a
    verification sweep then decides the verdict (tuned, marginal: spec met without the guard
    band, budget: spec not met). Writes final.s2p, report.json, report.md and the journal into the
    output folder.
    """
    from pathlib import Path

    from tunekit.commands.shared import console, err_console
    from tunekit.commands.view import watched_by_page
    from tunekit.procedures.apply import apply

    if resume and not out:
        raise click.UsageError("--resume continues an output folder: give it with --out")
    batch = units is not None or serials or serial_prompt or handler_url or (resume and (Path(out) / "production.json").exists())
    if batch:
        from tunekit.hardware.handler import HandlerClient
        from tunekit.procedures.production import production

        if dry_run or transfer_dir:
            raise click.UsageError("a production run (--units, --serials, --serial-prompt, --handler) takes neither "
                                   "--dry-run nor --transfer")
        handler = HandlerClient(handler_url) if handler_url else None
        ask = (lambda text: click.prompt(text, default="", show_default=False)) if (handler is None or serial_prompt) else None
        serial_list = [s.strip() for s in serials.split(",") if s.strip()] if serials else None
        with watched_by_page(view, view_host, view_port, err_console):
            result = production(run_dir, bench_path, units=units, serials=serial_list, handler=handler, ask=ask, out=out,
                                resume=resume, max_steps=max_steps, margin_db=margin_db, overrides=overrides,
                                console=err_console, accept_fixture=accept_fixture)
        done = len(result.units)
        console.print(f"{result.status}: {result.passed} of {done} units passed"
                      f"{f' ({100 * result.passed / done:.0f} %)' if done else ''}; report: {result.folder / 'report.html'}",
                      highlight=False)
        return
    with watched_by_page(view, view_host, view_port, err_console):
        result = apply(run_dir, bench_path, transfer_dir=transfer_dir, mapping=mapping, out=out, max_steps=max_steps,
                       dry_run=dry_run, resume=resume, overrides=overrides, console=err_console, margin_db=margin_db,
                       accept_fixture=accept_fixture)
    console.print(f"{result.status} after {result.steps} steps, verified margin {result.margin_db:+.2f} dB; "
                  f"report: {result.folder / 'report.md'}", highlight=False)
