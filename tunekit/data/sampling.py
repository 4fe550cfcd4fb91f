"""Collecting random (screw positions -> sweep) pairs from a filter model or a bench: the robot's procedure.

The paper's robot set the screws of one unit to uniformly random positions within their range and
recorded S11 at each; ``sample_dataset`` does the same against any filter model a recipe builds.
Pair ``i`` is drawn from the stream of chunk ``i // chunk_pairs`` (numpy ``default_rng([seed,
chunk])``), so a collection that was interrupted and resumed holds exactly the pairs an
uninterrupted one would.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tunekit.data.dataset import DatasetError, DatasetWriter, _open_h5
from tunekit.filters.base import Sweep


def uniform_screws(low: np.ndarray, high: np.ndarray, seed: int, start: int, stop: int, chunk_pairs: int) -> np.ndarray:
    """``(stop - start, m)`` uniform screw positions for pairs ``start..stop`` of the seeded sequence."""
    rows = []
    for chunk in range(start // chunk_pairs, (stop - 1) // chunk_pairs + 1):
        rng = np.random.default_rng([seed, chunk])
        block = low + (high - low) * rng.random((chunk_pairs, low.shape[0]))
        lo, hi = max(start, chunk * chunk_pairs), min(stop, (chunk + 1) * chunk_pairs)
        rows.append(block[lo - chunk * chunk_pairs : hi - chunk * chunk_pairs])
    return np.concatenate(rows, axis=0)


def sample_dataset(recipe, pairs: int, out: str | Path, *, device: str = "cpu", seed: int | None = None,
                   chunk_pairs: int = 256, console=None, live: bool | None = None) -> dict[str, Any]:
    """Sample ``pairs`` uniformly random screw states of the recipe's unit into ``out``.

    The source is the recipe's ``[filter]`` (unit ``[env].unit_seed``, measured a chunk at a time,
    batched) or, without one, its ``[hardware]`` bench (one unit, driven to each state in safe steps
    and swept, with a journal beside ``out`` unless the bench names one). Appends to ``out`` when it
    already holds a compatible collection (resume), up to ``pairs`` in total. The sampling seed
    defaults to the recipe's.

    Returns:
        ``{"path", "num_pairs", "added", "seconds"}``.
    """
    if pairs < 1:
        raise DatasetError(f"--pairs must be at least 1, got {pairs}")
    if chunk_pairs < 1:
        raise DatasetError(f"--chunk must be at least 1, got {chunk_pairs}")
    out = Path(out)
    seed = recipe.seed if seed is None else seed
    source = _Source(recipe, device, out)
    try:
        model, units = source.model, source.units
        low = model.screw_low.detach().cpu().double().numpy()
        high = model.screw_high.detach().cpu().double().numpy()
        tuned = model.tuned_screws(units)
        extra = {"tuned_screws": None if tuned is None else tuned[0].detach().cpu().double().tolist(),
                 "sampling_seed": seed, "unit_seed": recipe.env.unit_seed, "chunk_pairs": chunk_pairs, **source.table}
        already = _check_same_stream(out, extra) if out.exists() else 0
        header = dict(frequencies_mhz=model.frequencies_mhz.detach().cpu().double().numpy(),
                      screw_names=list(model.screw_names), screw_low=low, screw_high=high, spec=model.spec,
                      source="sample", source_path=str(recipe.path or recipe.name), recipe=recipe.to_toml(),
                      extra=extra, chunk_rows=chunk_pairs)
        started = time.monotonic()
        writer = None
        done = already
        try:
            with Progress(pairs, "sampling", "pairs", already, console, live) as progress:
                while done < pairs:
                    stop = min(pairs, (done // chunk_pairs + 1) * chunk_pairs)
                    screws = uniform_screws(low, high, seed, done, stop, chunk_pairs)
                    screws, sweep = source.measure(screws, lambda k: progress.update(done + k))
                    if writer is None:  # created (or resumed) once the first sweep says whether S21 comes too
                        writer = DatasetWriter(out, with_s21=sweep.s21 is not None, **header)
                    s21 = None if sweep.s21 is None else sweep.s21.detach().cpu().numpy()
                    done = writer.append(screws, sweep.s11.detach().cpu().numpy(), s21)
                    progress.update(done)
        finally:
            if writer is not None:
                writer.close()
    finally:
        source.close()
    return {"path": str(out), "num_pairs": max(done, already), "added": done - already,
            "seconds": time.monotonic() - started}


class _Source:
    """What ``sample_dataset`` measures: a recipe's filter model, or its hardware bench."""

    def __init__(self, recipe, device: str, out: Path):
        self.bench = None
        if recipe.has("filter"):
            self.model = recipe.build("filter", device=device)
            self.rows = None  # any batch at once
            self.table = {"filter": recipe.component("filter").resolved()}
        elif recipe.has("hardware"):
            bench = recipe.build("hardware")
            if not hasattr(bench, "filter_model"):
                raise DatasetError(f"[hardware] kind = {recipe.component('hardware').component.name!r} is not a bench "
                                   "(a VNA with a screw robot); sample from a [hardware] table of kind 'bench'")
            bench.resolve_spec()
            journal = None if getattr(bench, "journal_folder", None) else out.with_name(f"{out.stem}-journal")
            bench.connect(journal=journal)
            self.bench = bench
            try:
                self.model = bench.filter_model(dtype=torch.float64, reset_to="target")
            except BaseException:
                bench.close()
                raise
            self.rows = 1  # one unit on the bench: one state after another
            self.table = {"hardware": recipe.component("hardware").resolved()}
        else:
            raise DatasetError(f"recipe {recipe.name!r} has neither a [filter] nor a [hardware] table to sample from")
        self.units = self.model.units(torch.tensor([recipe.env.unit_seed], dtype=torch.int64, device=self.model.device))

    def measure(self, screws: np.ndarray, progress) -> tuple[np.ndarray, Sweep]:
        """The positions measured at (a bench reports where its robot got to) and their sweeps."""
        z = torch.as_tensor(screws, dtype=self.model.dtype, device=self.model.device)
        with torch.no_grad():
            if self.rows is None:
                return screws, self.model.measure(z, self.units.expand(z.shape[0]))
            sweeps, reached = [], []
            for k in range(z.shape[0]):
                sweeps.append(self.model.measure(z[k : k + 1], self.units))
                reached.append(self.model.env_positions())
                progress(k + 1)
        s21 = None if sweeps[0].s21 is None else torch.cat([s.s21 for s in sweeps])
        return np.stack(reached), Sweep(sweeps[0].frequencies_mhz, torch.cat([s.s11 for s in sweeps]), s21)

    def close(self) -> None:
        if self.bench is not None:
            self.bench.close()


def _check_same_stream(path: Path, extra: dict[str, Any]) -> int:
    """The pairs already committed to ``path``, after checking it was sampled the same way."""
    with _open_h5(path, "r") as f:
        committed = int(f.attrs.get("num_pairs", 0))
        try:
            stored = json.loads(f.attrs.get("extra", "{}"))
        except ValueError:
            stored = {}
        if f.attrs.get("source") != "sample":
            raise DatasetError(f"data set {str(path)!r} holds {f.attrs.get('source')!r} pairs, not sampled ones; "
                               "sample into a new --out file")
    for key in ("sampling_seed", "unit_seed", "chunk_pairs", "filter", "hardware", "tuned_screws"):
        if stored.get(key) != extra.get(key):
            raise DatasetError(f"data set {str(path)!r} cannot be resumed: it was sampled with {key} = {stored.get(key)!r}, "
                               f"now {extra.get(key)!r}; use the same settings or a new --out file")
    return committed


class Progress:
    """A rich bar on a terminal, a plain line every few seconds otherwise.

    Args:
        total: the amount to reach.
        label: what is going on ("sampling", "fitting").
        unit: what is counted ("pairs", "epochs").
        done: the amount already done (a resumed collection).
        console: rich console to draw on (stderr by default).
        live: draw a bar; default when the console is a terminal.
    """

    def __init__(self, total: int, label: str, unit: str, done: int = 0, console=None, live: bool | None = None,
                 log_every_s: float = 5.0):
        from rich.console import Console

        self.total, self.label, self.unit, self.done, self.first = total, label, unit, done, done
        self.console = console or Console(stderr=True)
        self.live = self.console.is_terminal if live is None else live
        self.log_every_s = log_every_s
        self._progress = None

    def __enter__(self) -> "Progress":
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
        from rich.progress import Progress as Bar

        self._start = self._last = time.monotonic()
        if self.live:
            self._progress = Bar(TextColumn(f"[bold]{self.label}"), BarColumn(), MofNCompleteColumn(), TextColumn(self.unit),
                                 TimeElapsedColumn(), TextColumn("{task.fields[text]}"), console=self.console)
            self._progress.__enter__()
            self._task = self._progress.add_task(self.label, total=self.total, completed=self.done, text="")
        return self

    def update(self, done: int, text: str | None = None) -> None:
        """Set the amount done; ``text`` defaults to the rate."""
        self.done = done
        if text is None:
            text = f"{(done - self.first) / max(time.monotonic() - self._start, 1e-9):,.0f} {self.unit}/s"
        if self._progress is not None:
            self._progress.update(self._task, completed=done, text=text)
        elif time.monotonic() - self._last >= self.log_every_s:
            self._last = time.monotonic()
            print(f"[tunekit] {self.label} {done}/{self.total} {self.unit}  {text}", file=sys.stderr, flush=True)

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)
