"""``tunekit dataset ...`` and ``tunekit surrogate ...``: thin commands over ``tunekit.data``."""

from __future__ import annotations

import json
from pathlib import Path

import click
from rich.table import Table

from tunekit.commands.shared import load_command_recipe, console, err_console


def _floats(text: str | None, what: str) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r}: give comma-separated numbers", param_hint=what) from None


def _names(text: str | None) -> list[str] | None:
    return None if text is None else [x.strip() for x in text.split(",") if x.strip()]


def _limit(values: list[float] | None):
    return None if values is None else (values[0] if len(values) == 1 else values)


@click.group()
def dataset():
    """Data sets of (screw positions -> S-parameter sweep) pairs (HDF5)."""


@dataset.command()
@click.argument("recipe", type=click.Path(dir_okay=False))
@click.argument("overrides", nargs=-1)
@click.option("--pairs", type=int, required=True, help="total pairs the file should hold (resumes up to this)")
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="data set file (.h5); appended to when it exists")
@click.option("--chunk", "chunk_pairs", type=int, default=256, show_default=True, help="pairs measured and saved at a time")
@click.option("--seed", type=int, help="sampling seed (default the recipe's)")
@click.option("--device", default=None, help="torch device (default the recipe's)")
def sample(recipe, overrides, pairs, out, chunk_pairs, seed, device):
    """Measure uniformly random screw states of RECIPE's filter unit into --out (the robot's procedure).

    An interrupted collection keeps every finished chunk; the same command resumes it.
    """
    from tunekit.data.sampling import sample_dataset
    from tunekit.experiment.runner import resolve_device

    loaded = load_command_recipe(recipe, overrides)
    result = sample_dataset(loaded, pairs, out, device=resolve_device(device or loaded.device), seed=seed,
                            chunk_pairs=chunk_pairs, console=err_console)
    console.print(f"{result['path']}: {result['num_pairs']} pairs ({result['added']} added in {result['seconds']:.1f} s)",
                  soft_wrap=True, highlight=False)


@dataset.command(name="import")
@click.argument("source", type=click.Path())
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="data set file to write (.h5)")
@click.option("--table", type=click.Path(dir_okay=False), help="Touchstone: side table CSV (file, screw columns)")
@click.option("--screws", help="comma-separated screw names (CSV columns or Touchstone parameters) to use")
@click.option("--low", help="screw lower limit(s): one value or one per screw (default the data's minimum)")
@click.option("--high", help="screw upper limit(s) (default the data's maximum)")
@click.option("--normalise", is_flag=True, help="map the screws linearly from [low, high] onto [-3, 3]")
@click.option("--unit", "screw_unit", help="unit of the screw positions (e.g. mm); default normalised for CSV")
@click.option("--passband-mhz", help="spec passband f1,f2 in MHz, stored with the set")
@click.option("--return-loss-db", type=float, help="spec return loss in dB (default 20 with --passband-mhz)")
@click.option("--limit", type=int, help="Touchstone: import only the first N files (sorted by name)")
@click.option("--force", is_flag=True, help="replace --out if it exists")
def import_(source, out, table, screws, low, high, normalise, screw_unit, passband_mhz, return_loss_db, limit, force):
    """Import SOURCE: a wide CSV file, or a folder of Touchstone files (layouts: docs/datasets.md)."""
    from tunekit.data.dataset import DatasetError
    from tunekit.data.importers import import_csv, import_touchstone

    if Path(out).exists() and not force:
        raise DatasetError(f"--out {out!r} exists; choose another file or pass --force to replace it")
    options = dict(screws=_names(screws), screw_low=_limit(_floats(low, "--low")), screw_high=_limit(_floats(high, "--high")),
                   normalise=normalise, passband_mhz=_floats(passband_mhz, "--passband-mhz"), return_loss_db=return_loss_db)
    path = Path(source)
    if path.is_dir():
        data = import_touchstone(path, out, table=table, limit=limit, screw_unit=screw_unit, **options)
    elif path.is_file():
        if table or limit:
            raise click.UsageError("--table and --limit apply to a Touchstone folder, not to a CSV file")
        data = import_csv(path, out, screw_unit=screw_unit or "normalised", **options)
    else:
        raise DatasetError(f"import source {source!r} does not exist (give a CSV file or a folder of Touchstone files)")
    console.print(f"{out}: {data.num_pairs} pairs, {data.num_screws} screws, {data.num_points} points"
                  f"{', with S21' if data.s21 is not None else ''}", soft_wrap=True, highlight=False)


@dataset.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def info(file, as_json):
    """Summarise a data set FILE: pairs, screws and their ranges, grid, spec, provenance."""
    from tunekit.data.dataset import read_dataset

    summary = dataset_summary(read_dataset(file))
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    table = Table(title=f"data set {file}", show_header=False)
    for key, value in summary.items():
        if key != "screws":
            table.add_row(key, str(value))
    console.print(table)
    screws = Table(title="screws")
    for column in ("screw", "low", "high", "sampled min", "sampled max"):
        screws.add_column(column)
    for row in summary["screws"]:
        screws.add_row(row["name"], f"{row['low']:g}", f"{row['high']:g}", f"{row['min']:g}", f"{row['max']:g}")
    console.print(screws)


def dataset_summary(data) -> dict:
    """A JSON-ready summary of a data set."""
    import numpy as np

    out = {
        "pairs": data.num_pairs,
        "points": data.num_points,
        "frequencies_mhz": f"{data.frequencies_mhz[0]:.6g} - {data.frequencies_mhz[-1]:.6g}",
        "s21": data.s21 is not None,
        "screw_unit": data.screw_unit,
        "spec": None if data.spec is None else f"S11 <= -{data.spec.return_loss_db:g} dB over {data.spec.passband_mhz[0]:g}-"
                                                f"{data.spec.passband_mhz[1]:g} MHz",
        "source": data.source,
        "source_path": data.source_path,
        "tunekit_version": data.tunekit_version,
        "created_utc": data.created_utc,
    }
    if data.spec is not None and data.num_pairs:
        band = (data.frequencies_mhz >= data.spec.passband_mhz[0]) & (data.frequencies_mhz <= data.spec.passband_mhz[1])
        if band.any():
            rl = -20 * np.log10(np.maximum(np.abs(data.s11[:, band]), 1e-15)).max(axis=1)
            out["worst_return_loss_db (min / median / max)"] = f"{rl.min():.2f} / {np.median(rl):.2f} / {rl.max():.2f}"
            out["pairs meeting the spec"] = int((rl >= data.spec.return_loss_db).sum())
    for key in ("sampling_seed", "unit_seed"):
        if key in data.extra:
            out[key] = data.extra[key]
    out["screws"] = [
        {"name": n, "low": float(lo), "high": float(hi),
         "min": float(data.screws[:, k].min()) if data.num_pairs else float("nan"),
         "max": float(data.screws[:, k].max()) if data.num_pairs else float("nan")}
        for k, (n, lo, hi) in enumerate(zip(data.screw_names, data.screw_low, data.screw_high))
    ]
    return out


@click.group()
def surrogate():
    """Neural surrogate filter models fitted to a data set."""


@surrogate.command()
@click.argument("dataset_file", metavar="DATASET", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="surrogate file to write (.pt)")
@click.option("--hidden", default="256,256,256", show_default=True, help="hidden layer widths")
@click.option("--activation", type=click.Choice(["relu", "silu", "tanh", "gelu"]), default="silu", show_default=True)
@click.option("--target", type=click.Choice(["complex", "db"]), default="complex", show_default=True,
              help="predict real/imag parts (keeps phase, smooth in the screws) or dB magnitude")
@click.option("--pca", "pca_components", type=int, help="predict this many PCA coefficients of the sweep")
@click.option("--no-s21", is_flag=True, help="model S11 only even when the set has S21")
@click.option("--validation", "validation_fraction", type=float, default=0.2, show_default=True, help="held-out share")
@click.option("--epochs", "max_epochs", type=int, default=3000, show_default=True, help="at most this many epochs")
@click.option("--patience", type=int, default=150, show_default=True, help="stop this many epochs after the best")
@click.option("--batch", "batch_size", type=int, default=128, show_default=True)
@click.option("--lr", type=float, default=2e-3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--time-limit", "time_limit_s", type=float, help="stop after this many seconds, keeping the best weights")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False),
              help="predicted vs held-out curves (default: MODEL.png next to --out)")
@click.option("--threads", type=int, help="torch CPU threads (1 is fastest on a busy 2-core machine)")
@click.option("--device", default="cpu", show_default=True)
def fit(dataset_file, out, hidden, activation, target, pca_components, no_s21, validation_fraction, max_epochs, patience,
        batch_size, lr, seed, time_limit_s, plot_path, threads, device):
    """Fit a surrogate to DATASET, report its validation error in dB and save it to --out."""
    import torch

    from tunekit.data.dataset import read_dataset
    from tunekit.data.fitting import FitSettings, fit_surrogate
    from tunekit.data.sampling import Progress
    from tunekit.experiment.runner import resolve_device

    if threads:
        torch.set_num_threads(threads)
    widths = [int(w) for w in _floats(hidden, "--hidden")]
    settings = FitSettings(hidden=widths, activation=activation, target=target, pca_components=pca_components,
                           include_s21=not no_s21, validation_fraction=validation_fraction, max_epochs=max_epochs,
                           patience=patience, batch_size=batch_size, lr=lr, seed=seed, time_limit_s=time_limit_s)
    settings.check()
    data = read_dataset(dataset_file)
    with Progress(max_epochs, "fitting", "epochs", console=err_console, log_every_s=30.0) as progress:
        show = lambda epoch, train, validation, best: progress.update(  # noqa: E731
            epoch, f"train {train:.2e}  validation {validation:.2e}  best {best:.2e}")
        result = fit_surrogate(data, settings, device=resolve_device(device), progress=show)
    saved = result.save(out)
    plot = result.plot(plot_path or Path(out).with_suffix(".png"))
    report = result.report
    table = Table(title=f"surrogate {saved} (validation on {report['num_validation']} held-out pairs)", show_header=False)
    table.add_row("S11 error, dB (mean / p95 / worst)",
                  f"{report['s11_db_error_mean']:.3f} / {report['s11_db_error_p95']:.3f} / {report['s11_db_error_worst']:.3f}"
                  f"  (curves floored at {report['error_floor_db']:g} dB)")
    if "s21_db_error_mean" in report:
        table.add_row("S21 error, dB (mean / p95)", f"{report['s21_db_error_mean']:.3f} / {report['s21_db_error_p95']:.3f}")
    if "worst_return_loss_error_db_mean" in report:
        table.add_row("worst in-band return loss error, dB (mean / p95)",
                      f"{report['worst_return_loss_error_db_mean']:.3f} / {report['worst_return_loss_error_db_p95']:.3f}")
    table.add_row("training", f"{report['num_train']} pairs, {report['epochs']} epochs (best {report['best_epoch']}, "
                              f"stopped by {report['stopped']}), {report['seconds']:.1f} s")
    table.add_row("plot", str(plot))
    console.print(table)


@surrogate.command(name="info")
@click.argument("model", type=click.Path(dir_okay=False))
def surrogate_info(model):
    """Summarise a surrogate file: screws, grid, spec, architecture, validation error."""
    from tunekit.data.surrogate import read_surrogate_file

    data = read_surrogate_file(model)
    table = Table(title=f"surrogate {model}", show_header=False)
    f = data["frequencies_mhz"]
    rows = {
        "tunekit version": data["tunekit_version"],
        "screws": f"{data['num_screws']}: {', '.join(data['screw_names'])}",
        "grid": f"{f.shape[0]} points, {float(f[0]):.6g} - {float(f[-1]):.6g} MHz",
        "outputs": f"{', '.join(data['outputs'])} as {data['target']}",
        "architecture": f"{data['architecture']['hidden']} {data['architecture']['activation']}"
                        + (f", PCA {data['pca_basis'].shape[0]}" if data.get("pca_basis") is not None else ""),
        "spec": data.get("spec"),
        "trained on": data.get("dataset"),
    }
    for key, value in rows.items():
        table.add_row(key, str(value))
    for key, value in (data.get("validation") or {}).items():
        table.add_row(f"validation {key}", f"{value:.4g}" if isinstance(value, float) else str(value))
    console.print(table)
