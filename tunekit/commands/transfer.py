"""``tunekit transfer``: the command line over ``tunekit.procedures.transfer``."""

from __future__ import annotations

import click


@click.command(name="transfer")
@click.argument("recipe")
@click.argument("rest", nargs=-1)
@click.option("--out", type=click.Path(file_okay=False), help="run folder (default runs/<name>-<timestamp>)")
@click.option("--runs", "runs_root", default="runs", show_default=True, type=click.Path(file_okay=False),
              help="where new run folders go")
@click.option("--device", help="torch device (cpu, cuda, cuda:1); overrides the recipe's")
def transfer(recipe, rest, out, runs_root, device):
    """Transfer a trained policy to a new unit as RECIPE's [transfer] says; REST are dotted key=value overrides.

    Fits the inverse model on the source run's recorded pairs, fits one mapping per k of
    [transfer].pairs from k random placements of the new unit, evaluates the old policy through
    each (and the baselines) and writes a run folder with summary.json and plots/fig12_transfer.png.
    """
    from tunekit.commands.shared import load_command_recipe, print_summary, err_console
    from tunekit.procedures.transfer import run_transfer

    loaded = load_command_recipe(recipe, rest)
    result = run_transfer(loaded, out=out, runs_root=runs_root, device=device, console=err_console)
    _print_table(result.summary)
    print_summary({k: v for k, v in result.summary.items() if k in ("strategy", "inverse_model", "seconds")},
                   result.folder.path)


def _print_table(summary: dict) -> None:
    from rich.table import Table

    from tunekit.commands.shared import console

    table = Table(title=f"transfer ({summary['strategy']}) to unit {summary['target']['unit_seed']}")
    for column in ("mapping", "tuned", "mean steps", "steps / oracle"):
        table.add_column(column)
    for row in summary["results"].values():
        if "error" in row:
            table.add_row(row["mapping"], f"[red]{row['error']}", "", "")
            continue
        ratio = row.get("steps_over_oracle_mean")
        table.add_row(row["mapping"], f"{row['successes']}/{row['episodes']}",
                      "-" if row["mean_steps"] is None else f"{row['mean_steps']:.1f}",
                      "-" if ratio is None else f"{ratio:.2f}")
    console.print(table)
