"""``tunekit eval``: evaluate a trained run again."""

from __future__ import annotations

import click
from rich.console import Console
from rich.markup import escape
from rich.table import Table


@click.command(name="eval")
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--episodes", type=click.IntRange(min=1), help="test episodes (default the run's eval.episodes)")
@click.option("--individual-seed", type=int, help="test on this unit (individual) instead of eval.unit_seeds")
@click.option("--device", default="cpu", show_default=True, help="torch device (cpu, cuda, cuda:1)")
def eval_command(run_dir, episodes, individual_seed, device):
    """Evaluate the trained policy of RUN_DIR with its [eval] protocol; writes RUN_DIR/eval-<time>.json."""
    from tunekit.experiment.runner import resolve_device
    from tunekit.runfolder import RunFolder
    from tunekit.experiment.training import evaluate_run

    note = RunFolder.open(run_dir).stale_note()
    if note:
        Console(stderr=True).print(f"[yellow]note:[/] {escape(note)}; evaluating its last checkpoint", highlight=False)
    out = evaluate_run(run_dir, episodes=episodes, individual_seed=individual_seed, device=resolve_device(device))
    console = Console()
    table = Table(title=f"evaluation of {run_dir} ({out['checkpoint'] or 'no checkpoint: a tuner that does not learn'})",
                  show_header=False)
    for key, value in out["eval"].items():
        table.add_row(f"eval.{key}", f"{value:.4g}" if isinstance(value, float) else str(value))
    console.print(table)
    console.print(f"written: {out['path']}")
