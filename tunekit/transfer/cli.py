"""``tunekit transfer``: the command line over ``tunekit.transfer.procedure``."""

from __future__ import annotations

import click


def add_commands(cli: click.Group) -> None:
    @cli.command(name="transfer")
    @click.argument("recipe")
    @click.argument("rest", nargs=-1)
    @click.option("--out", type=click.Path(file_okay=False), help="run folder (default runs/<name>-<timestamp>)")
    @click.option("--runs", "runs_root", default="runs", show_default=True, type=click.Path(file_okay=False),
                  help="where new run folders go")
    @click.option("--device", help="torch device (cpu, cuda, cuda:1); overrides the recipe's")
    @click.option("--pairs", "num_pairs", type=click.IntRange(min=2), default=10_000, show_default=True,
                  help="with `pairs`: how many random states of the trained unit to record")
    def transfer(recipe, rest, out, runs_root, device, num_pairs):
        """Transfer a trained policy to a new unit as RECIPE's [transfer] says (dotted key=value overrides follow).

        `tunekit transfer pairs RUN_DIR [--pairs N]` instead records (screw positions -> sweep) pairs
        of a trained run's unit by random placements, for a source trained without [train] record_pairs.
        """
        from tunekit.cli import _load, _plugins, _print_summary, err_console

        if recipe == "pairs":
            if len(rest) != 1:
                raise click.UsageError("usage: tunekit transfer pairs RUN_DIR [--pairs N]")
            _plugins()
            path, count = record_source_pairs(rest[0], num_pairs, device or "cpu")
            click.echo(f"{count} pairs in {path}")
            return
        from tunekit.transfer.procedure import run_transfer

        loaded = _load(recipe, rest)
        result = run_transfer(loaded, out=out, runs_root=runs_root, device=device, console=err_console)
        _print_table(result.summary)
        _print_summary({k: v for k, v in result.summary.items() if k in ("strategy", "inverse_model", "seconds")},
                       result.folder.path)


def record_source_pairs(run_dir: str, count: int, device: str = "cpu"):
    """Sample ``count`` random states of a trained run's unit into ``<run>/pairs.h5``."""
    import torch

    from tunekit.errors import TunekitError
    from tunekit.transfer.procedure import load_source
    from tunekit.transfer.recorder import PAIRS_FILE, record_by_sampling

    source = load_source(run_dir, device, key="RUN_DIR")
    path = source.folder.path / PAIRS_FILE
    if path.exists():
        raise TunekitError(f"{path} exists already; delete it to record anew")
    model = source.built.filter_model
    units = model.units(torch.tensor([source.unit_seed]))
    return path, record_by_sampling(path, model, units, count, seed=source.recipe.seed)


def _print_table(summary: dict) -> None:
    from rich.table import Table

    from tunekit.cli import console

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
