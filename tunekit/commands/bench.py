"""Commands: ``tunekit bench serve``, ``tunekit bench journal-to-dataset``, ``tunekit apply``."""

from __future__ import annotations

import click


@click.group(name="bench")
def bench_group():
    """Hardware benches: the loopback simulator, journals."""


@bench_group.command(name="serve")
@click.option("--preset", default="easy-2", show_default=True, help="coupling-matrix preset of the simulated filter")
@click.option("--unit-seed", default=0, show_default=True, help="which unit of the filter sits on the bench")
@click.option("--start-seed", default=0, show_default=True, help="seed of the random screw positions at power-up")
@click.option("--persona", type=click.Choice(["rohde-schwarz", "keysight-ena", "keysight-pna"]), default="rohde-schwarz",
              show_default=True, help="which VNA the server claims to be (all dialects are understood)")
@click.option("--vna-port", default=0, show_default=True, help="VNA port on 127.0.0.1 (0: a free one)")
@click.option("--robot-port", default=0, show_default=True, help="robot port on 127.0.0.1 (0: a free one)")
@click.option("--sweep-time", "sweep_time_s", default=0.0, show_default=True, help="simulated sweep time, seconds")
@click.option("--lifetime", "lifetime_s", default=3600.0, show_default=True, help="stop by itself after this many seconds")
@click.option("--write", "write_path", type=click.Path(dir_okay=False), help="also write the bench TOML to this file")
def serve(preset, unit_seed, start_seed, persona, vna_port, robot_port, sweep_time_s, lifetime_s, write_path):
    """Run the loopback bench (a SCPI VNA and a GRBL robot on 127.0.0.1) until Ctrl-C."""
    import torch

    from tunekit.cli import console
    from tunekit.hardware.loopback import LoopbackBench

    torch.set_num_threads(1)  # one small sweep per request: threads only add contention
    loop = LoopbackBench(preset=preset, unit_seed=unit_seed, start_seed=start_seed, persona=persona,
                         vna_port=vna_port, robot_port=robot_port, sweep_time_s=sweep_time_s, lifetime_s=lifetime_s)
    with loop:
        toml = f"# tunekit apply RUN_DIR --bench bench.toml   (loopback bench, unit {unit_seed} of {preset})\n" + loop.bench_toml()
        if write_path:
            with open(write_path, "w", encoding="utf-8") as handle:
                handle.write(toml)
        console.print(f"loopback VNA   ({persona}): TCPIP::{loop.host}::{loop.vna.port}::SOCKET", highlight=False)
        console.print(f"loopback robot (GRBL):  socket://{loop.host}:{loop.robot.port}", highlight=False)
        console.print(f"unit {unit_seed} of {preset!r}, screws {', '.join(loop.model.screw_names)} at "
                      f"{', '.join(f'{v:+.3f}' for v in loop.start_positions)}", highlight=False)
        console.print("bench TOML" + (f" (written to {write_path})" if write_path else "") + ":", highlight=False)
        click.echo(toml)
        console.print(f"serving until Ctrl-C (or {lifetime_s:g} s)", highlight=False)
        try:
            loop.vna.wait()
        except KeyboardInterrupt:
            pass


@bench_group.command(name="journal-to-dataset")
@click.argument("journal", type=click.Path(file_okay=False, exists=True))
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="the tunekit data set (.h5) to write")
def journal_to_dataset(journal, out):
    """Turn a bench JOURNAL folder into a tunekit data set (one pair per measured position)."""
    from tunekit.cli import console
    from tunekit.hardware.journal import journal_dataset

    data = journal_dataset(journal, out)
    console.print(f"{data.num_pairs} pairs ({data.num_screws} screws, {data.num_points} points) written to {out}")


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
def apply_command(run_dir, overrides, bench_path, transfer_dir, mapping, out, max_steps, dry_run, resume):
    """Tune one unit on a bench with the policy trained in RUN_DIR.

    OVERRIDES are dotted key=value changes to the bench file (hardware.max_move=0.1).
    Stops when the spec is met or the step budget ends; writes final.s2p, report.json, report.md
    and the journal into the output folder.
    """
    from tunekit.cli import console, err_console
    from tunekit.hardware.apply import apply

    if resume and not out:
        raise click.UsageError("--resume continues an output folder: give it with --out")
    result = apply(run_dir, bench_path, transfer_dir=transfer_dir, mapping=mapping, out=out, max_steps=max_steps, dry_run=dry_run,
                   resume=resume, overrides=overrides, console=err_console)
    console.print(f"{result.status} after {result.steps} steps, margin {result.margin_db:+.2f} dB; "
                  f"report: {result.folder / 'report.md'}", highlight=False)
