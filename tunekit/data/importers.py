"""Importers: measured pairs from a wide CSV file or from a folder of Touchstone files.

**CSV wide layout** (one pair per row, a header row first; lines starting with ``#`` are skipped)::

    R1,R2,R3,R4,S11_re@725.0,S11_im@725.0,S11_re@725.5,S11_im@725.5,...,S21_re@725.0,S21_im@725.0,...
    -1.25,0.40,2.10,-0.33,0.912,-0.301,0.905,-0.322,...

- screw columns come first; each header is the screw's name (every column before the first
  S-parameter column is a screw unless ``screws=[...]`` picks some, the others are then ignored);
- S-parameter columns are named ``<S11|S21>_<part>@<frequency>[unit]``: ``part`` is ``re`` and
  ``im`` (real and imaginary part) or ``dB`` (magnitude, 20 log10|S|) with an optional ``deg``
  (phase in degrees; without it the phase is unknown and stored as 0, ``extra.phase_known = false``);
  ``frequency`` is a number, in MHz unless followed by ``Hz``, ``kHz``, ``MHz`` or ``GHz``
  (``S11_dB@0.7315GHz``). One parameter uses one representation; S21 is optional and, when given,
  uses the same frequency grid as S11.

**Touchstone folder**: every ``*.s1p``/``*.s2p`` file (read by scikit-rf) is one pair; all have the
same port count (1: S11 only; 2: S11 and S21) and the same frequency grid. The screw positions
come from a side table (a CSV with a ``file`` column naming each Touchstone file, then one column
per screw) or from the comment line ``! Parameters = {name=value; ...}`` that CST and other EM
tools write; ``screws=[...]`` chooses which parameters are screws (default: every parameter that
differs between the files).

Both importers reject NaN, duplicate screw states, frequencies that are not finite, positive and
strictly increasing (after unit scaling: ``1e308 GHz`` is ``inf``), S-parameters a passive filter
cannot have (``|S| > 1 + 1e-3``) and malformed input with an error naming the file and line, row or
column and the value, and write the data set atomically (nothing is left on failure).

Both read their files line by line (a line holds at most ``MAX_LINE_CHARS``), a CSV in chunks of
rows converted to numbers as they come, and refuse a sweep of more than ``MAX_SWEEP_POINTS`` points
before it is read whole (a Touchstone file is counted before scikit-rf parses it).
Screw limits default to the data's range; ``normalise=True`` maps them linearly onto [-3, 3] (the
normalised screw unit), recording the original limits and unit in ``extra``.
"""

from __future__ import annotations

import codecs
import csv
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from tunekit.data.dataset import (Dataset, DatasetError, check_frequencies, find_duplicate_states, first_not_passive,
                                  passivity_problem, write_dataset)
from tunekit.filters.base import Spec
from tunekit.limits import MAX_LINE_CHARS, MAX_SWEEP_POINTS, describe_bytes

S_COLUMN = re.compile(r"^\s*(S11|S21)_(re|im|dB|db|deg)@\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(Hz|kHz|MHz|GHz)?\s*$")
_TO_MHZ = {None: 1.0, "Hz": 1e-6, "kHz": 1e-3, "MHz": 1.0, "GHz": 1e3}
NORMALISED_RANGE = (-3.0, 3.0)


def _spec(passband_mhz: Sequence[float] | None, return_loss_db: float | None) -> Spec | None:
    if passband_mhz is None:
        return None
    try:
        return Spec(passband_mhz=(float(passband_mhz[0]), float(passband_mhz[1])),
                    return_loss_db=20.0 if return_loss_db is None else float(return_loss_db))
    except (ValueError, IndexError, TypeError) as exc:
        raise DatasetError(f"passband_mhz {passband_mhz!r} / return_loss_db {return_loss_db!r}: {exc}") from None


def _limits(screws: np.ndarray, names: list[str], low, high, where: str) -> tuple[np.ndarray, np.ndarray]:
    m = len(names)

    def expand(value, fallback, key):
        if value is None:
            return fallback
        if np.ndim(value) != 0 and len(value) != m:
            raise DatasetError(f"{where}: {key} has {len(value)} values but there are {m} screws {names}")
        return np.broadcast_to(np.asarray(value, dtype=np.float64), (m,)).copy()

    lo = expand(low, screws.min(axis=0), "screw_low")
    hi = expand(high, screws.max(axis=0), "screw_high")
    outside = (screws < lo - 1e-12) | (screws > hi + 1e-12)
    if outside.any():
        row, k = map(int, np.argwhere(outside)[0])
        raise DatasetError(f"{where}: pair {row} sets screw {names[k]!r} to {screws[row, k]:g}, outside the limits "
                           f"[{lo[k]:g}, {hi[k]:g}] given")
    flat = ~(hi > lo)
    if flat.any():
        k = int(np.argmax(flat))
        raise DatasetError(f"{where}: screw {names[k]!r} never moves (always {lo[k]:g}); it is not a screw of this data "
                           "set: leave it out (screws=[...]) or give its limits")
    return lo, hi


def _finish(where: str, out, *, frequencies_mhz, screws, s11, s21, names, row_labels, screw_low, screw_high,
            normalise: bool, screw_unit: str, spec: Spec | None, source: str, source_path: str,
            extra: dict[str, Any]) -> Dataset:
    duplicate = find_duplicate_states(screws)
    if duplicate:
        a, b = duplicate
        raise DatasetError(f"{where}: {row_labels[a]} and {row_labels[b]} have the same screw positions "
                           f"{dict(zip(names, screws[a].tolist()))}; a data set maps each screw state to one sweep: "
                           "drop or average the repeats")
    low, high = _limits(screws, names, screw_low, screw_high, where)
    if normalise:
        a, b = NORMALISED_RANGE
        extra = {**extra, "original_screw_low": low.tolist(), "original_screw_high": high.tolist(),
                 "original_screw_unit": screw_unit}
        screws = a + (b - a) * (screws - low) / (high - low)
        low, high, screw_unit = np.full(len(names), a), np.full(len(names), b), "normalised"
    data = Dataset(frequencies_mhz=frequencies_mhz, screws=screws, s11=s11, s21=s21, screw_names=names,
                   screw_low=low, screw_high=high, spec=spec, screw_unit=screw_unit, source=source,
                   source_path=source_path, extra=extra)
    if out is not None:
        write_dataset(out, data)
        data.path = Path(out)
    return data


# ---------------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------------


def text_lines(path: Path, where: str) -> Iterator[str]:
    """The UTF-8 lines of ``path`` (a BOM dropped), read one at a time; a line that is not UTF-8, holds a
    NUL byte or is longer than ``MAX_LINE_CHARS`` is a ``DatasetError`` naming its number."""
    with path.open("rb") as handle:
        number = 0
        while True:
            raw = handle.readline(MAX_LINE_CHARS + 1)
            if not raw:
                return
            number += 1
            if len(raw) > MAX_LINE_CHARS:
                raise DatasetError(f"{where} line {number} is longer than {describe_bytes(MAX_LINE_CHARS)} "
                                   "(tunekit.limits.MAX_LINE_CHARS); is it a text file of measurements?")
            if number == 1 and raw.startswith(codecs.BOM_UTF8):
                raw = raw[len(codecs.BOM_UTF8):]
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise DatasetError(f"{where} line {number}: byte {raw[exc.start:exc.start + 1]!r} is not UTF-8 text; "
                                   "save the file as UTF-8 (is it a binary or spreadsheet file?)") from None
            if "\x00" in line:
                raise DatasetError(f"{where} line {number}: a NUL byte; a CSV or Touchstone file is a text file")
            yield line


def read_text(path: Path, where: str) -> str:
    """The UTF-8 text of ``path`` (``text_lines`` joined)."""
    return "".join(text_lines(path, where))


#: rows of a CSV converted to numbers at a time (only these rows are kept as text)
CSV_CHUNK_ROWS = 4096


def import_csv(path: str | Path, out: str | Path | None = None, *, screws: Sequence[str] | None = None,
               screw_low=None, screw_high=None, normalise: bool = False, screw_unit: str = "normalised",
               passband_mhz: Sequence[float] | None = None, return_loss_db: float | None = None) -> Dataset:
    """Read a wide-layout CSV (module docstring) into a data set, written to ``out`` when given."""
    path = Path(path)
    where = f"CSV {str(path)!r}"
    if not path.is_file():
        raise DatasetError(f"{where} does not exist")
    lines = (line for line in text_lines(path, where) if not line.lstrip().startswith("#"))
    reader = csv.reader(lines)
    try:
        header = next(reader)
    except StopIteration:
        raise DatasetError(f"{where} is empty; it needs a header row and one row per pair") from None
    except csv.Error as exc:
        raise DatasetError(f"{where}: the header row cannot be parsed ({exc})") from None
    layout = _csv_layout(header, screws, where)
    width = len(header)
    chunks: dict[str, list[np.ndarray]] = {"screws": [], "S11": [], "S21": []}
    line_numbers: list[int] = []
    rows: list[list[str]] = []
    try:
        for fields in reader:
            if not fields or all(not f.strip() for f in fields):
                continue
            if len(fields) != width:
                raise DatasetError(f"{where} line {reader.line_num}: {len(fields)} fields, but the header has {width}; "
                                   "every row must have one value per column")
            rows.append(fields)
            line_numbers.append(reader.line_num)
            if len(rows) == CSV_CHUNK_ROWS:
                _csv_chunk(rows, line_numbers[-len(rows):], header, layout, where, chunks)
                rows = []
    except csv.Error as exc:
        raise DatasetError(f"{where} line {reader.line_num}: {exc}") from None
    if rows:
        _csv_chunk(rows, line_numbers[-len(rows):], header, layout, where, chunks)
    if not line_numbers:
        raise DatasetError(f"{where} has a header but no rows of data")
    s11 = np.concatenate(chunks["S11"])
    s21 = np.concatenate(chunks["S21"]) if chunks["S21"] else None
    return _finish(
        where, out, frequencies_mhz=layout["frequencies_mhz"], screws=np.concatenate(chunks["screws"]), s11=s11,
        s21=s21, names=layout["screw_names"], row_labels=[f"line {n}" for n in line_numbers], screw_low=screw_low,
        screw_high=screw_high, normalise=normalise, screw_unit=screw_unit, spec=_spec(passband_mhz, return_loss_db),
        source="csv", source_path=str(path), extra={"phase_known": layout["phase_known"]},
    )


def _csv_chunk(rows: list[list[str]], line_numbers: list[int], header: list[str], layout: dict[str, Any], where: str,
               chunks: dict[str, list[np.ndarray]]) -> None:
    """Convert one chunk of CSV rows to screws and S-parameters (appended to ``chunks``), refusing a cell
    that is not a finite number or an S-parameter a passive filter cannot have."""
    width = len(header)
    numbers = np.empty((len(rows), width), dtype=np.float64)
    used = sorted(set(layout["screw_columns"]) | {c for cols in layout["columns"].values() for c in cols})
    for r, fields in enumerate(rows):
        for c in used:
            cell = fields[c].strip()
            try:
                numbers[r, c] = float(cell)
            except ValueError:
                raise DatasetError(f"{where} line {line_numbers[r]}, column {header[c]!r}: {cell!r} is not a number") from None
            if not np.isfinite(numbers[r, c]):
                raise DatasetError(f"{where} line {line_numbers[r]}, column {header[c]!r}: {cell!r} is not a finite number; "
                                   "remove the row or fill in the measurement")
    columns = layout["columns"]

    def parameter(name: str) -> np.ndarray | None:
        if f"{name}_re" in columns:
            return numbers[:, columns[f"{name}_re"]] + 1j * numbers[:, columns[f"{name}_im"]]
        if f"{name}_dB" in columns:
            with np.errstate(over="ignore", invalid="ignore"):  # 1e308 dB is inf: refused below, by cell
                magnitude = 10.0 ** (numbers[:, columns[f"{name}_dB"]] / 20.0)
                phase = np.deg2rad(numbers[:, columns[f"{name}_deg"]]) if f"{name}_deg" in columns else 0.0
                return magnitude * np.exp(1j * phase)
        return None

    for name in ("S11", "S21"):
        values = parameter(name)
        if values is None:
            continue
        bad = first_not_passive(values)
        if bad is not None:
            r, k = bad
            cells = ", ".join(f"{header[cols[k]]!r} = {rows[r][cols[k]].strip()!r}"
                              for part, cols in columns.items() if part.startswith(name + "_"))
            raise DatasetError(passivity_problem(f"{where} line {line_numbers[r]} ({cells})", name, values[r, k],
                                                 layout["frequencies_mhz"][k]))
        chunks[name].append(values)
    chunks["screws"].append(numbers[:, layout["screw_columns"]].copy())


def _without_partner(grid: np.ndarray, other: np.ndarray) -> np.ndarray:
    """The frequencies of ``grid`` with none of ``other`` within 1e-9 MHz (+ 1e-12 relative): a sorted
    search, so 100,001 points take milliseconds, not a pairwise comparison."""
    if not len(other):
        return grid
    ref = np.sort(other)
    at = np.searchsorted(ref, grid)
    below, above = ref[np.clip(at - 1, 0, len(ref) - 1)], ref[np.clip(at, 0, len(ref) - 1)]
    distance = np.minimum(np.abs(below - grid), np.abs(above - grid))
    return grid[distance > 1e-9 + 1e-12 * np.abs(grid)]


def _csv_layout(header: list[str], screws: Sequence[str] | None, where: str) -> dict[str, Any]:
    """Which columns are screws, and which hold each part of S11/S21 at which frequency."""
    grids, leading = _header_columns(header, where)
    screw_columns = _screw_columns(header, leading, screws, where)
    columns: dict[str, list[int]] = {}
    reference: np.ndarray | None = None
    phase_known = True
    for param in ("S11", "S21"):
        parts = {p: grids.pop(f"{param}_{p}") for p in ("re", "im", "dB", "deg") if f"{param}_{p}" in grids}
        if not parts:
            continue
        _check_representation(param, parts, where)
        phase_known = phase_known and not ("dB" in parts and "deg" not in parts)
        first_part = next(iter(parts))
        own = np.array([f for f, _ in parts[first_part]])
        for p, cols in parts.items():
            freqs = np.array([f for f, _ in cols])
            if reference is None:
                check_frequencies(freqs, where, lambda k, cols=cols: f"column {header[cols[k][1]]!r}")
                reference = freqs
            if p != first_part:
                for have, lack, grid, other in ((first_part, p, own, freqs), (p, first_part, freqs, own)):
                    lacking = _without_partner(grid, other)
                    if len(lacking):
                        raise DatasetError(f"{where}: {param}_{have}@{lacking[0]:g} has no partner: missing column "
                                           f"{param}_{lack}@{lacking[0]:g}")
            if freqs.shape != reference.shape or not np.allclose(freqs, reference, rtol=1e-12, atol=1e-9):
                extra = sorted(set(np.round(freqs, 9)) ^ set(np.round(reference, 9)))
                raise DatasetError(f"{where}: the {param}_{p} columns are on a different frequency grid from S11_"
                                   f"{'re' if 'S11_re' in columns else 'dB'} ({len(freqs)} vs {len(reference)} points"
                                   f"{f'; e.g. missing column at {extra[0]:g} MHz' if extra else ', in another order'}); "
                                   "every part must list the same frequencies in the same order")
            columns[f"{param}_{p}"] = [c for _, c in cols]
    return {"screw_columns": screw_columns, "screw_names": [header[c].strip() for c in screw_columns],
            "columns": columns, "frequencies_mhz": reference, "phase_known": phase_known}


def _header_columns(header: list[str], where: str) -> tuple[dict[str, list[tuple[float, int]]], list[int]]:
    """``({"S11_re": [(MHz, column), ...], ...}, leading columns)``: the S-parameter columns by part, and the
    columns before them (the screws)."""
    grids: dict[str, list[tuple[float, int]]] = {}
    leading: list[int] = []
    for c, name in enumerate(header):
        match = S_COLUMN.match(name)
        if match:
            param, part, value, unit = match.groups()
            part = "dB" if part.lower() == "db" else part
            grids.setdefault(f"{param}_{part}", []).append((float(value) * _TO_MHZ[unit], c))
        elif name.strip().startswith(("S11", "S21", "S12", "S22")) and "@" in name:
            raise DatasetError(f"{where}: column {c + 1} {name!r} looks like an S-parameter column but does not follow "
                               "<S11|S21>_<re|im|dB|deg>@<frequency>[Hz|kHz|MHz|GHz], e.g. S11_re@731.5")
        elif grids:
            raise DatasetError(f"{where}: column {c + 1} {name!r} comes after the S-parameter columns; screw columns come "
                               "first, then the S-parameter columns")
        elif not name.strip():
            raise DatasetError(f"{where}: column {c + 1} has an empty header; every screw column needs its screw's name")
        else:
            leading.append(c)
    if "S11_re" not in grids and "S11_im" not in grids and "S11_dB" not in grids:
        raise DatasetError(f"{where}: no S11 columns found; name them S11_re@<MHz> and S11_im@<MHz>, or S11_dB@<MHz>")
    for key, cols in grids.items():
        if len(cols) > MAX_SWEEP_POINTS:
            raise DatasetError(f"{where}: {len(cols):,} {key} columns, more than the {MAX_SWEEP_POINTS:,} frequency points "
                               "a sweep may have (tunekit.limits.MAX_SWEEP_POINTS)")
    return grids, leading


def _screw_columns(header: list[str], leading: list[int], screws: Sequence[str] | None, where: str) -> list[int]:
    """The columns of ``screws`` (default every leading column), in that order."""
    names_all = [header[c].strip() for c in leading]
    if len(set(names_all)) != len(names_all):
        raise DatasetError(f"{where}: screw column names repeat: {names_all}")
    if screws is None:
        screw_columns = leading
    else:
        missing = [s for s in screws if s not in names_all]
        if missing:
            raise DatasetError(f"{where}: screw column(s) {missing} are missing; the leading columns are {names_all}")
        screw_columns = [leading[names_all.index(s)] for s in screws]
    if not screw_columns:
        raise DatasetError(f"{where}: no screw columns; the first columns must name the screws, before the S-parameter columns")
    return screw_columns


def _check_representation(param: str, parts: dict[str, list[tuple[float, int]]], where: str) -> None:
    """One representation per parameter (re/im or dB[/deg]), each part with its partner."""
    if ("re" in parts or "im" in parts) and ("dB" in parts or "deg" in parts):
        raise DatasetError(f"{where}: {param} is given both as re/im and as dB/deg columns; use one representation")
    pairs = [("re", "im")] if ("re" in parts or "im" in parts) else ([("dB", "deg")] if "deg" in parts else [])
    for a, b in pairs:
        for have, lack in ((a, b), (b, a)):
            if have in parts and lack not in parts:
                raise DatasetError(f"{where}: {param}_{have} columns have no {param}_{lack} partners; "
                                   f"missing column {param}_{lack}@{parts[have][0][0]:g}")


# ---------------------------------------------------------------------------------------------
# Touchstone
# ---------------------------------------------------------------------------------------------

_PARAMETERS = re.compile(r"^\s*!\s*Parameters\s*=\s*\{(.*)\}\s*$", re.I)


def touchstone_parameters(path: Path) -> dict[str, float]:
    """``{name: value}`` from a ``! Parameters = {a=1; b=2}`` comment line (empty when there is none)."""
    with path.open(encoding="utf-8", errors="replace") as handle:
        for line in handle:
            if not line.lstrip().startswith("!"):
                if line.strip():
                    break
                continue
            match = _PARAMETERS.match(line)
            if match:
                out: dict[str, float] = {}
                for item in match.group(1).split(";"):
                    if not item.strip():
                        continue
                    key, sep, value = item.partition("=")
                    if not sep:
                        raise DatasetError(f"Touchstone {str(path)!r}: parameter {item.strip()!r} in the Parameters comment "
                                           "is not of the form name=value")
                    name = key.strip()
                    if not name:
                        raise DatasetError(f"Touchstone {str(path)!r}: parameter {item.strip()!r} in the Parameters comment "
                                           "has an empty name; each parameter is name=value, the name being the screw's")
                    if name in out:
                        raise DatasetError(f"Touchstone {str(path)!r}: parameter {name!r} appears twice in the Parameters "
                                           "comment; each screw has one position")
                    try:
                        out[name] = float(value)
                    except ValueError:
                        raise DatasetError(f"Touchstone {str(path)!r}: parameter {name!r} = {value.strip()!r} "
                                           "is not a number") from None
                return out
    return {}


Records = tuple[list[tuple[float, int, str]], int] | None


def _frequency_records(path: Path, ports: int) -> Records:
    """``[(frequency as written, line, token)]`` of a Touchstone file and its count of numbers; None
    for a layout this reader does not know (scikit-rf reads it: leave the file to scikit-rf).

    Reads the data lines as Touchstone 1.x/2.x write them: after comments (``!``), the option line
    (``#``) and keywords (``[...]``), records of ``1 + 2 * ports**2`` numbers, frequency first. One
    line at a time, before scikit-rf parses the file: more numbers than ``MAX_SWEEP_POINTS`` records
    (and a 2-port file's noise data) hold is refused whatever the layout, so no sweep too large to
    parse reaches scikit-rf.
    """
    where = f"Touchstone {str(path)!r}"
    record = 1 + 2 * ports * ports
    most = MAX_SWEEP_POINTS * (record + (5 if ports == 2 else 0))
    frequencies: list[tuple[float, int, str]] = []
    count, known = 0, True
    for number, line in enumerate(text_lines(path, where), start=1):
        line = line.split("!", 1)[0].strip()
        if not line or line.startswith("#") or line.startswith("["):
            continue
        tokens = line.split()
        for token in tokens if known else ():
            try:
                value = float(token)
            except ValueError:
                known = False
                break
            if count % record == 0:
                frequencies.append((value, number, token))
            count += 1
        if not known:
            count += len(tokens)
        if count > most:
            raise DatasetError(f"{where} line {number}: more than {MAX_SWEEP_POINTS:,} frequency points, the most a sweep "
                               "may have (tunekit.limits.MAX_SWEEP_POINTS); resample or split the sweep")
    if known and count % record == 0 and len(frequencies) > MAX_SWEEP_POINTS and ports != 2:
        raise DatasetError(f"{where}: {len(frequencies):,} frequency points, more than the {MAX_SWEEP_POINTS:,} a sweep "
                           "may have (tunekit.limits.MAX_SWEEP_POINTS); resample or split the sweep")
    return (frequencies, count) if known else None


def _check_frequencies_increase(path: Path, ports: int, points_read: int, found: Records) -> None:
    """Refuse a Touchstone file whose frequencies do not strictly increase (scikit-rf silently drops points)."""
    where = f"Touchstone {str(path)!r}"
    record = 1 + 2 * ports * ports
    if found is None:
        return
    frequencies, count = found
    for k, ((before, _, _), (value, line, _)) in enumerate(zip(frequencies, frequencies[1:]), start=1):
        if not value > before:
            if ports == 2 and k == points_read and (count - k * record) % 5 == 0:
                return  # Touchstone 1.x: 2-port noise parameters follow, starting again at a lower frequency
            raise DatasetError(f"{where} line {line}: frequency {value:g} does not increase on the previous {before:g}; "
                               "the points of a sweep must be in increasing frequency, each once")
    if count % record == 0 and len(frequencies) != points_read:
        raise DatasetError(f"{where}: {len(frequencies)} frequency points in the file, but {points_read} read; "
                           "is a point repeated?")


def import_touchstone(folder: str | Path, out: str | Path | None = None, *, table: str | Path | None = None,
                      screws: Sequence[str] | None = None, pattern: str = "*.s*p", screw_low=None,
                      screw_high=None, normalise: bool = False, screw_unit: str | None = None,
                      passband_mhz: Sequence[float] | None = None, return_loss_db: float | None = None,
                      limit: int | None = None) -> Dataset:
    """Read a folder of Touchstone files (module docstring) into a data set, written to ``out``.

    Args:
        folder: the folder.
        out: the ``.h5`` file to write, or None to only read.
        table: side table CSV (``file`` column, then screw columns); default: the Parameters comments.
        screws: names of the parameters (or table columns) that are screws.
        pattern: file glob (Touchstone suffixes ``.sNp`` only); a file with other than 1 or 2 ports is refused.
        limit: read only the first ``limit`` files (sorted by name).
    """
    import skrf

    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"Touchstone folder {str(folder)!r} does not exist or is not a folder")
    files = sorted(p for p in folder.glob(pattern) if p.is_file() and re.fullmatch(r"\.s\d+p", p.suffix.lower()))
    if limit is not None:
        files = files[:limit]
    if not files:
        raise DatasetError(f"Touchstone folder {str(folder)!r} holds no files matching {pattern!r}")
    s11, s21, grid, ports = [], [], None, None
    for path in files:
        found = _frequency_records(path, int(path.suffix[2:-1]))  # counted before scikit-rf parses it
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # 1e308 GHz overflows: refused below, by line
                network = skrf.Network(str(path))
        except Exception as exc:  # scikit-rf raises many kinds on malformed files
            raise DatasetError(f"Touchstone {str(path)!r} cannot be read by scikit-rf: {type(exc).__name__}: {exc}") from None
        if network.nports not in (1, 2):
            raise DatasetError(f"Touchstone {str(path)!r} has {network.nports} ports; tunekit data sets hold 1-port (S11) "
                               "or 2-port (S11, S21) sweeps. Export the filter's two ports only")
        if network.f.shape[0] < 2:
            raise DatasetError(f"Touchstone {str(path)!r} holds {network.f.shape[0]} frequency point(s); a sweep needs at "
                               "least 2 (is the file empty or cut short?)")
        if network.nports != int(path.suffix[2:-1]):
            found = _frequency_records(path, network.nports)
        if network.f.shape[0] > MAX_SWEEP_POINTS:
            raise DatasetError(f"Touchstone {str(path)!r} holds {network.f.shape[0]:,} frequency points, more than the "
                               f"{MAX_SWEEP_POINTS:,} a sweep may have (tunekit.limits.MAX_SWEEP_POINTS)")
        _check_frequencies_increase(path, network.nports, network.f.shape[0], found)
        _check_plausible(path, network, found)
        if ports is None:
            ports, first = network.nports, path
        elif network.nports != ports:
            raise DatasetError(f"Touchstone {str(path)!r} has {network.nports} port(s) but {first.name!r} has {ports}; "
                               "every file of a data set must have the same port count")
        frequencies = network.f / 1e6
        if grid is None:
            grid = frequencies
        elif frequencies.shape != grid.shape or not np.allclose(frequencies, grid, rtol=1e-9, atol=0):
            raise DatasetError(f"Touchstone {str(path)!r} is on a different frequency grid ({frequencies.shape[0]} points, "
                               f"{frequencies[0]:g}-{frequencies[-1]:g} MHz) from {files[0].name!r} ({grid.shape[0]} points, "
                               f"{grid[0]:g}-{grid[-1]:g} MHz); resample them to one grid first")
        s11.append(network.s[:, 0, 0])
        if ports == 2:
            s21.append(network.s[:, 1, 0])
    if table is not None:
        positions, names = _side_table(Path(table), files, screws)
    else:
        positions, names = _comment_positions(files, screws, str(folder))
    return _finish(
        f"Touchstone folder {str(folder)!r}", out, frequencies_mhz=grid, screws=positions, s11=np.stack(s11),
        s21=np.stack(s21) if ports == 2 else None, names=names, row_labels=[f"file {p.name!r}" for p in files],
        screw_low=screw_low, screw_high=screw_high, normalise=normalise,
        screw_unit=screw_unit or ("normalised" if table is not None else "as in the files"),
        spec=_spec(passband_mhz, return_loss_db), source="touchstone", source_path=str(folder),
        extra={"files": [p.name for p in files], "positions_from": "table" if table is not None else "comments"},
    )


def _check_plausible(path: Path, network, found: Records) -> None:
    """Refuse frequencies (in MHz, after scaling) that are not finite, positive and increasing, and
    S-parameters a passive filter cannot have; the message names the file's line and the value."""
    where = f"Touchstone {str(path)!r}"
    records = found[0] if found is not None else []

    def point(k: int) -> str:
        if k < len(records):
            return f"line {records[k][1]} (frequency {records[k][2]})"
        return f"point {k + 1}"

    frequencies = network.f / 1e6
    check_frequencies(frequencies, where, point)
    bad = first_not_passive(network.s)
    if bad is not None:
        k, i, j = bad
        raise DatasetError(passivity_problem(f"{where} {point(k)}", f"S{i + 1}{j + 1}", network.s[k, i, j], frequencies[k]))


def _comment_positions(files: list[Path], screws: Sequence[str] | None, folder: str) -> tuple[np.ndarray, list[str]]:
    parameters = [touchstone_parameters(p) for p in files]
    for path, params in zip(files, parameters):
        if not params:
            raise DatasetError(f"Touchstone {str(path)!r} has no '! Parameters = {{name=value; ...}}' comment; give the "
                               "screw positions in a side table (--table) instead")
    if screws is None:
        order = list(parameters[0])
        screws = [k for k in order if len({p.get(k) for p in parameters}) > 1]
        if not screws:
            raise DatasetError(f"Touchstone folder {folder!r}: no parameter differs between the files, so none can be a "
                               "screw; name the screws with --screws")
    for path, params in zip(files, parameters):
        missing = [s for s in screws if s not in params]
        if missing:
            raise DatasetError(f"Touchstone {str(path)!r}: parameter(s) {missing} are missing from its Parameters comment "
                               f"(it has {', '.join(sorted(params))})")
    return np.array([[p[s] for s in screws] for p in parameters], dtype=np.float64), list(screws)


def _side_table(table: Path, files: list[Path], screws: Sequence[str] | None) -> tuple[np.ndarray, list[str]]:
    where = f"side table {str(table)!r}"
    if not table.is_file():
        raise DatasetError(f"{where} does not exist")
    reader = csv.reader(line for line in text_lines(table, where) if not line.lstrip().startswith("#"))
    header = [h.strip() for h in next(reader, [])]
    if "file" not in header:
        raise DatasetError(f"{where}: no 'file' column; the header must be file,<screw names...> (got {header})")
    names = [h for h in header if h != "file"] if screws is None else list(screws)
    missing = [s for s in names if s not in header]
    if missing:
        raise DatasetError(f"{where}: screw column(s) {missing} are missing; its columns are {header}")
    rows: dict[str, np.ndarray] = {}
    for fields in reader:
        if not fields or all(not f.strip() for f in fields):
            continue
        if len(fields) != len(header):
            raise DatasetError(f"{where} line {reader.line_num}: {len(fields)} fields, but the header has {len(header)}")
        record = dict(zip(header, (f.strip() for f in fields)))
        values = []
        for s in names:
            try:
                values.append(float(record[s]))
            except ValueError:
                raise DatasetError(f"{where} line {reader.line_num}, column {s!r}: {record[s]!r} is not a number") from None
        if not np.all(np.isfinite(values)):
            raise DatasetError(f"{where} line {reader.line_num}: a screw position is NaN or Inf")
        name = Path(record["file"]).name
        if name in rows:
            raise DatasetError(f"{where} line {reader.line_num}: file {name!r} is listed twice")
        rows[name] = np.array(values)
    lacking = [p.name for p in files if p.name not in rows]
    if lacking:
        raise DatasetError(f"{where} has no row for {len(lacking)} Touchstone file(s), e.g. {lacking[0]!r}; every file "
                           "needs its screw positions")
    return np.stack([rows[p.name] for p in files]), names


def write_csv(data: Dataset, path: str | Path, parts: str = "re/im") -> Path:
    """Write ``data`` in the wide CSV layout ``import_csv`` reads (``parts``: ``re/im``, ``dB/deg`` or ``dB``)."""
    if parts not in ("re/im", "dB/deg", "dB"):
        raise DatasetError(f"CSV parts {parts!r}: use 're/im', 'dB/deg' or 'dB'")
    names = parts.split("/")
    header, blocks = list(data.screw_names), [data.screws]
    for param, values in (("S11", data.s11), ("S21", data.s21)):
        if values is None:
            continue
        convert = {"re": values.real, "im": values.imag, "dB": 20 * np.log10(np.maximum(np.abs(values), 1e-15)),
                   "deg": np.rad2deg(np.angle(values))}
        for part in names:
            header += [f"{param}_{part}@{f!r}" for f in data.frequencies_mhz.tolist()]
            blocks.append(convert[part])
    path = Path(path)
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in np.concatenate(blocks, axis=1).tolist():
            writer.writerow([repr(v) for v in row])
    return path
