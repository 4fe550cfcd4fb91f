"""Collecting random (screw positions -> sweep) pairs from a filter model: the robot's procedure.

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
    """Sample ``pairs`` uniformly random screw states of the recipe's filter unit into ``out``.

    Appends to ``out`` when it already holds a compatible collection (resume), up to ``pairs`` in
    total. The unit is ``[env].unit_seed`` of the recipe; the sampling seed defaults to the recipe's.

    Returns:
        ``{"path", "num_pairs", "added", "seconds"}``.
    """
    if pairs < 1:
        raise DatasetError(f"--pairs must be at least 1, got {pairs}")
    if chunk_pairs < 1:
        raise DatasetError(f"--chunk must be at least 1, got {chunk_pairs}")
    model = recipe.build("filter", device=device)
    seed = recipe.seed if seed is None else seed
    unit_seed = recipe.env.unit_seed
    units = model.units(torch.tensor([unit_seed], dtype=torch.int64, device=model.device))
    low = model.screw_low.detach().cpu().double().numpy()
    high = model.screw_high.detach().cpu().double().numpy()
    probe = model.measure(((model.screw_low + model.screw_high) / 2).unsqueeze(0), units)
    tuned = model.tuned_screws(units)
    extra = {"tuned_screws": None if tuned is None else tuned[0].detach().cpu().double().tolist(),
             "sampling_seed": seed, "unit_seed": unit_seed, "chunk_pairs": chunk_pairs,
             "filter": recipe.component("filter").resolved()}
    out = Path(out)
    if out.exists():
        _check_same_stream(out, extra)
    spec = model.spec
    started = time.monotonic()
    with DatasetWriter(out, frequencies_mhz=model.frequencies_mhz.detach().cpu().double().numpy(),
                       screw_names=list(model.screw_names), screw_low=low, screw_high=high,
                       with_s21=probe.s21 is not None, spec=spec, source="sample",
                       source_path=str(recipe.path or recipe.name), recipe=recipe.to_toml(), extra=extra,
                       chunk_rows=chunk_pairs) as writer:
        already = writer.num_pairs
        with _Progress(pairs, already, console, live) as progress:
            while writer.num_pairs < pairs:
                start = writer.num_pairs
                stop = min(pairs, (start // chunk_pairs + 1) * chunk_pairs)
                screws = uniform_screws(low, high, seed, start, stop, chunk_pairs)
                z = torch.as_tensor(screws, dtype=model.dtype, device=model.device)
                with torch.no_grad():
                    sweep = model.measure(z, units.expand(z.shape[0]))
                s21 = None if sweep.s21 is None else sweep.s21.detach().cpu().numpy()
                writer.append(screws, sweep.s11.detach().cpu().numpy(), s21)
                progress.update(writer.num_pairs)
        total = writer.num_pairs
    return {"path": str(out), "num_pairs": total, "added": max(0, total - already),
            "seconds": time.monotonic() - started}


def _check_same_stream(path: Path, extra: dict[str, Any]) -> None:
    with _open_h5(path, "r") as f:
        try:
            stored = json.loads(f.attrs.get("extra", "{}"))
        except ValueError:
            stored = {}
        if f.attrs.get("source") != "sample":
            raise DatasetError(f"data set {str(path)!r} holds {f.attrs.get('source')!r} pairs, not sampled ones; "
                               "sample into a new --out file")
    for key in ("sampling_seed", "unit_seed", "chunk_pairs", "filter", "tuned_screws"):
        if stored.get(key) != extra[key]:
            raise DatasetError(f"data set {str(path)!r} cannot be resumed: it was sampled with {key} = {stored.get(key)!r}, "
                               f"now {extra[key]!r}; use the same settings or a new --out file")


class _Progress:
    """A rich bar over the pairs on a terminal; a plain line every few seconds otherwise."""

    def __init__(self, total: int, done: int, console, live: bool | None, log_every_s: float = 5.0):
        from rich.console import Console

        self.total, self.done, self.first = total, done, done
        self.console = console or Console(stderr=True)
        self.live = self.console.is_terminal if live is None else live
        self.log_every_s = log_every_s
        self._progress = None

    def __enter__(self) -> "_Progress":
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self._start = self._last = time.monotonic()
        if self.live:
            self._progress = Progress(TextColumn("[bold]sampling"), BarColumn(), MofNCompleteColumn(), TextColumn("pairs"),
                                      TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[rate]}"),
                                      console=self.console)
            self._progress.__enter__()
            self._task = self._progress.add_task("sample", total=self.total, completed=self.done, rate="")
        return self

    def update(self, done: int) -> None:
        self.done = done
        elapsed = max(time.monotonic() - self._start, 1e-9)
        rate = f"{(done - self.first) / elapsed:,.0f} pairs/s"
        if self._progress is not None:
            self._progress.update(self._task, completed=done, rate=rate)
        elif time.monotonic() - self._last >= self.log_every_s:
            self._last = time.monotonic()
            print(f"[tunekit] sampled {done}/{self.total} pairs  {rate}", file=sys.stderr, flush=True)

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)
