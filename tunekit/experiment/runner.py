"""``tunekit run``: validate, create the run folder, train and evaluate, write the summary.

The runner owns the run folder's life (``run.json`` status, interruption, resume); training and
evaluation live in ``tunekit.experiment.training``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from rich.markup import escape

from tunekit.errors import TunekitError, WriteError
from tunekit.experiment.preflight import preflight
from tunekit.experiment.training import train
from tunekit.plugins import get_plugins
from tunekit.recipe import Recipe, load_recipe
from tunekit.runfolder import STATUS_COMPLETED, RunFolder
from tunekit.runs.checkpoint import check_resumable
from tunekit.settings import DEVICE_PATTERN, DEVICE_RULE


@dataclass
class RunResult:
    folder: RunFolder
    summary: dict[str, Any]


def resolve_device(requested: str) -> str:
    """Check that the torch device exists here; 'cuda' without a GPU is a clear error."""
    if not isinstance(requested, str) or not DEVICE_PATTERN.match(requested):
        raise TunekitError(f"device {requested!r} is not a torch device; {DEVICE_RULE}")
    if requested.startswith("cuda") and not torch.cuda.is_available():
        raise TunekitError(
            f"device {requested!r} was asked for, but torch sees no CUDA GPU here (torch {torch.__version__}); "
            "use --device cpu, or install a CUDA build of torch on a machine with a GPU"
        )
    if requested == "mps" and not torch.backends.mps.is_available():
        raise TunekitError("device 'mps' was asked for, but this torch build has no MPS support here; use --device cpu")
    return requested


def run(
    recipe: Recipe,
    out: str | Path | None = None,
    runs_root: str | Path = "runs",
    device: str | None = None,
    console=None,
) -> RunResult:
    """Run a validated recipe into a new run folder, created once the preflight has built everything."""
    device = resolve_device(device or recipe.device)
    built = preflight(recipe, device)
    folder = RunFolder.create(recipe.name, root=runs_root, out=out)
    start_run(folder, recipe, device)
    with folder.recording():
        summary = _execute(recipe, folder, device, console, resume=False, built=built)
        folder.write_summary(summary)
    return RunResult(folder, summary)


def start_run(folder: RunFolder, recipe: Recipe, device: str) -> None:
    """``folder.start`` of a new run; where it cannot write (a full disk) the empty folder is removed again."""
    try:
        folder.start(recipe, get_plugins().versions(), device)
    except WriteError:
        folder.discard_unstarted()
        raise


def resume(run_dir: str | Path, device: str | None = None, console=None) -> RunResult:
    """Continue an interrupted run from its last checkpoint."""
    folder = RunFolder.open(run_dir)
    info = folder.read_info()
    if info.status == STATUS_COMPLETED:
        raise TunekitError(
            f"run {str(folder.path)!r} has already completed; nothing to resume. "
            f"Start a new run with: tunekit run {folder.recipe_path}"
        )
    state, pid = folder.running_process()
    if state == "alive":
        raise TunekitError(f"run {str(folder.path)!r} is still running (process {pid}, host {info.host!r}); "
                           "stop it (Ctrl-C) before resuming, or wait for it to finish")
    if state == "stale" and console is not None:
        console.print(f"[yellow]note:[/] {escape(folder.stale_note() or '')}", highlight=False)
    if not folder.recipe_path.exists():
        raise TunekitError(f"run {str(folder.path)!r} has no recipe.toml, so it cannot be resumed")
    recipe = load_recipe(folder.recipe_path, saved=True)
    device = resolve_device(device or info.device or recipe.device)
    if recipe.has("agent"):  # refuse before run.json or metrics are touched
        check_resumable(recipe, folder)
    try:
        folder.start(recipe, get_plugins().versions(), device, resumed=True)
    except WriteError as exc:  # run.json is as it was: the same command works once there is room
        raise WriteError(f"{exc}. Nothing was changed in the run folder: free some space, then run the same "
                         f"command again (tunekit run --resume {folder.path})", exc.path, exc.free_bytes) from None
    with folder.recording():
        summary = _execute(recipe, folder, device, console, resume=True)
        folder.write_summary(summary)
    return RunResult(folder, summary)


def _execute(recipe: Recipe, folder: RunFolder, device: str, console, resume: bool, built=None) -> dict[str, Any]:
    if recipe.has("agent"):
        return train(recipe, folder, device=device, console=console, resume=resume, built=built)
    return _without_agent(recipe, folder, device)


def _without_agent(recipe: Recipe, folder: RunFolder, device: str) -> dict[str, Any]:
    """A recipe with no [agent]: build and measure what it composes, and say that nothing trains."""
    summary: dict[str, Any] = {"trained": False, "note": "the recipe has no [agent] table, so nothing was trained"}
    if recipe.has("filter"):
        model = recipe.build("filter", device=device)
        settings = recipe.env
        generator = torch.Generator(device="cpu").manual_seed(recipe.seed)
        units = model.units(torch.tensor([settings.unit_seed], device=model.device))
        low, high = model.screw_low.cpu(), model.screw_high.cpu()
        starts = (low + (high - low) * torch.rand(64, model.num_screws, generator=generator)).to(model.device, model.dtype)
        random_units = units.expand(64)
        random = model.spec.worst_return_loss_db(model.measure(starts, random_units))
        summary["filter"] = {
            "kind": recipe.component("filter").component.name,
            "num_screws": model.num_screws,
            "num_points": int(model.frequencies_mhz.numel()),
            "spec_return_loss_db": model.spec.return_loss_db,
            "random_starts_worst_return_loss_db_mean": float(random.mean()),
        }
        tuned = model.tuned_screws(units)
        if tuned is not None:
            sweep = model.measure(tuned, units)
            summary["filter"]["tuned_worst_return_loss_db"] = float(model.spec.worst_return_loss_db(sweep)[0])
            summary["filter"]["tuned_passes_spec"] = bool(model.spec.passes(sweep)[0])
    return summary
