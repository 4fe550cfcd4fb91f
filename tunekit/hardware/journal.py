"""The bench journal: every move and measurement, appended and flushed as it happens.

Format ``tunekit-bench-journal`` version 1, a folder::

    journal.jsonl            one JSON object per line, written, flushed and fsync'ed one by one
    touchstone/000012.s2p    the sweep of measurement seq 12 (.s1p when only S11 was read)

Every record has ``seq`` (increasing, also across resumed sessions), ``type``, ``time_utc``
(ISO 8601) and ``t_s`` (seconds since the session began). Types and their fields:

- ``session``: a bench connected: ``format``, ``format_version``, ``screw_names``, ``screw_low``,
  ``screw_high``, ``max_move``, ``on_limit``, ``dry_run``, ``vna`` and ``robot`` (identities and
  settings), ``positions`` at connect, ``resumed`` (True when the journal already had records).
- ``moving``: a move about to be sent: ``before`` and ``target`` ``(m,)`` (a process killed during
  the motion leaves this as its last record, so a resume knows the unit stands at one of the two).
- ``move``: ``requested`` / ``applied`` ``(m,)`` relative moves (normalised screw units), ``before``
  and ``after`` positions read from the robot, ``limited`` ``(m,)`` which screws the safety layer
  cut (soft limit or maximum move), ``dry_run``, ``duration_s``.
- ``measure``: ``positions`` ``(m,)``, ``touchstone`` (path relative to the folder), ``points``,
  ``start_mhz``/``stop_mhz``, ``worst_return_loss_db`` and ``margin_db`` when a spec is known,
  ``timings_s`` (sweep, transfer, errors, total), ``attempts``.
- ``fault``: ``error`` (the ``TunekitError`` class), ``message``, ``during`` (connect, move,
  measure, stop), ``positions`` (last known), ``resumable``.
- ``stop``: motion stopped on request (``reason``: interrupt, fault, ...).
- ``note``: anything a caller adds (``tunekit apply`` writes one per step: step, action, margin).

Each Touchstone file starts with ``! Parameters = {R1=0.25; R2=-1.5}`` (the screw positions of that
measurement) so ``tunekit dataset import`` reads the folder as it reads CST exports;
``journal_dataset()`` turns a journal into a ``tunekit-dataset`` directly (repeated positions are
measured again on a bench; it keeps the latest sweep of each position).

A crash can cut the last line short; ``read_journal`` skips such a line and says so.

``read_journal`` reads the file line by line (each at most ``tunekit.limits.MAX_LINE_CHARS``) and
checks every record against ``JournalRecord``: a ``type`` the journal writes, positions as lists of
finite numbers, a ``touchstone`` name inside the journal folder. A record that fails is a
``RecordError`` (exit 2) naming the file, the line and the key.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import time
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, Field

from tunekit.errors import TunekitError
from tunekit.limits import MAX_LINE_CHARS
from tunekit.records import Record, RecordError, validate_record
from tunekit.safety import confined
from tunekit.writing import write_error

FORMAT = "tunekit-bench-journal"
FORMAT_VERSION = 1
JOURNAL_FILE = "journal.jsonl"
TOUCHSTONE_DIR = "touchstone"


class JournalError(TunekitError):
    """A journal folder that cannot be read or written."""

    exit_code = 1


#: the record types a journal writes (module docstring)
RECORD_TYPES = ("session", "moving", "move", "measure", "fault", "stop", "note")


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


FiniteFloat = Annotated[float, AfterValidator(_finite)]


class JournalRecord(Record):
    """One line of ``journal.jsonl``: the fields a reader relies on are checked, the others kept."""

    type: Literal[RECORD_TYPES]
    seq: Annotated[int, Field(ge=0)] = 0
    positions: list[FiniteFloat] | None = None
    before: list[FiniteFloat] | None = None
    after: list[FiniteFloat] | None = None
    target: list[FiniteFloat] | None = None
    touchstone: str | None = None


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def plain_json(value: Any) -> Any:
    """``value`` as plain JSON data: arrays and tensors as lists, non-finite floats as None."""
    if isinstance(value, np.ndarray):
        return plain_json(value.tolist())
    if isinstance(value, np.generic):
        return plain_json(value.item())
    if isinstance(value, dict):
        return {k: plain_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain_json(v) for v in value]
    if hasattr(value, "tolist"):  # torch tensors
        return plain_json(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN or inf; a reader in another language would refuse the line
    return value


class Journal:
    """Appends records to ``folder/journal.jsonl`` and sweeps to ``folder/touchstone/``.

    Args:
        folder: the journal folder (created; an existing journal is continued).
        fsync: also fsync each record (survives a power cut; costs a disk sync per record).
        screw_names: names for the ``! Parameters`` comments of the Touchstone files.
    """

    def __init__(self, folder: str | Path, fsync: bool = True, screw_names: list[str] | None = None):
        self.folder = Path(folder)
        try:
            (self.folder / TOUCHSTONE_DIR).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise JournalError(f"journal folder {str(self.folder)!r} cannot be created: {exc}") from None
        self.path = self.folder / JOURNAL_FILE
        existing = read_journal(self.folder, missing_ok=True)
        self.resumed = bool(existing)
        self.seq = max((r.get("seq", 0) for r in existing), default=0)
        self.fsync = fsync
        self.screw_names = screw_names
        self._t0 = time.monotonic()
        self._file = self.path.open("a", encoding="utf-8")
        self.timings_s: dict[str, float] = {"record": 0.0}

    def record(self, type: str, **fields: Any) -> dict[str, Any]:
        """Append one record (flushed before this returns); the record written."""
        start = time.perf_counter()
        self.seq += 1
        record = {"seq": self.seq, "type": type, "time_utc": _now(), "t_s": round(time.monotonic() - self._t0, 6)}
        record.update(plain_json(fields))
        line = json.dumps(record, allow_nan=False)
        if self._file.closed:
            raise JournalError(f"journal {str(self.path)!r} is closed")
        try:
            self._file.write(line + "\n")
            self._file.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:  # a full disk: the records before this one are intact
            raise write_error(exc, self.path, "free some space, then continue with --resume") from None
        self.timings_s["record"] = time.perf_counter() - start
        return record

    def touchstone_stem(self) -> Path:
        """Where the Touchstone file of the *next* record goes, without its suffix (``touchstone/000013``).

        The caller writes it (``tunekit.filters.export.write_touchstone``) and records the path
        relative to ``folder``.
        """
        return self.folder / TOUCHSTONE_DIR / f"{self.seq + 1:06d}"

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def last_positions(records: list[dict[str, Any]]) -> list[np.ndarray] | None:
    """Where a journal leaves the screws: ``[positions]``, or ``[before, target]`` after an unfinished move.

    None when no record holds positions.
    """
    for record in reversed(records):
        if record.get("type") == "moving":
            return [np.asarray(record["before"], dtype=np.float64), np.asarray(record["target"], dtype=np.float64)]
        if record.get("type") == "session" or record.get("type") == "move" and record.get("dry_run"):
            continue  # a session records what the robot claimed at connect; a dry run moved nothing
        for key in ("after", "positions"):
            if record.get(key) is not None:
                return [np.asarray(record[key], dtype=np.float64)]
    return None


def read_journal(folder: str | Path, missing_ok: bool = False) -> list[dict[str, Any]]:
    """Every complete record of a journal folder (or of a ``journal.jsonl`` path), in order.

    Each record is checked against ``JournalRecord`` and returned as written (a dict). A last line
    cut short by a crash is skipped; a damaged line elsewhere is an error naming it.

    Raises:
        JournalError: the journal is missing (unless ``missing_ok``) or a line before the last is not JSON.
        RecordError: a line longer than ``MAX_LINE_CHARS``, not UTF-8, or a record that is not one the
            journal writes (naming the file, the line number and the key).
        UnsafeFileError: a record's ``touchstone`` names a file outside the journal folder.
    """
    path = Path(folder)
    if path.is_dir() or not path.suffix:
        path = path / JOURNAL_FILE
    if not path.exists():
        if missing_ok:
            return []
        raise JournalError(f"journal {str(path)!r} does not exist")
    root = path.parent
    records = []
    try:
        with path.open(encoding="utf-8", newline="") as handle:
            number, line = 0, handle.readline(MAX_LINE_CHARS + 1)
            while line:
                number += 1
                if len(line.rstrip("\r\n")) > MAX_LINE_CHARS:
                    raise RecordError(f"journal {str(path)!r} line {number} is longer than {MAX_LINE_CHARS} characters "
                                      "(tunekit.limits.MAX_LINE_CHARS); it is not a line tunekit wrote")
                following = handle.readline(MAX_LINE_CHARS + 1)
                if line.strip():
                    try:
                        data = json.loads(line)
                    except (json.JSONDecodeError, RecursionError):
                        if not following:
                            break  # a write interrupted by a crash: everything before it is intact
                        raise JournalError(f"journal {str(path)!r} line {number} is not valid JSON; the file was "
                                           "edited or damaged") from None
                    record = validate_record(data, JournalRecord, f"line {number} of journal", path,
                                             "The file was edited or damaged")
                    if record.touchstone is not None:
                        confined(root, record.touchstone, f"journal {str(path)!r} line {number}: touchstone")
                    records.append(data)
                line = following
    except UnicodeDecodeError as exc:
        raise RecordError(f"journal {str(path)!r} is not UTF-8 text (byte {exc.object[exc.start:exc.start + 1]!r}); "
                          "it is not a file tunekit wrote") from None
    except OSError as exc:
        raise JournalError(f"journal {str(path)!r} cannot be read ({exc.strerror or exc})") from None
    return records


def journal_dataset(folder: str | Path, out: str | Path | None = None):
    """The journal's measurements as a ``tunekit.data.Dataset`` (written to ``out`` when given).

    Positions are the robot's read-back positions of each measurement; when one position was
    measured several times the latest sweep is kept.
    """
    import skrf

    from tunekit.data.dataset import Dataset, spec_from_dict, write_dataset

    folder = Path(folder)
    records = read_journal(folder)
    sessions = [r for r in records if r["type"] == "session"]
    measures = [r for r in records if r["type"] == "measure" and r.get("touchstone")]
    if not sessions or not measures:
        raise JournalError(f"journal {str(folder)!r} has no measurements to turn into a data set")
    session = sessions[-1]
    latest: dict[tuple, dict] = {}
    for record in measures:
        latest[tuple(np.round(record["positions"], 9))] = record
    screws, s11, s21, grid = [], [], [], None
    for record in latest.values():
        network = skrf.Network(str(folder / record["touchstone"]))
        f = network.f / 1e6
        if grid is None:
            grid = f
        elif f.shape != grid.shape or not np.allclose(f, grid, rtol=1e-9, atol=0):
            raise JournalError(f"journal {str(folder)!r}: {record['touchstone']} is on another frequency grid; "
                               "a data set holds one grid")
        screws.append(record["positions"])
        s11.append(network.s[:, 0, 0])
        if network.nports == 2:
            s21.append(network.s[:, 1, 0])
    data = Dataset(
        frequencies_mhz=grid, screws=np.asarray(screws), s11=np.stack(s11),
        s21=np.stack(s21) if len(s21) == len(s11) else None, screw_names=session["screw_names"],
        screw_low=session["screw_low"], screw_high=session["screw_high"],
        spec=spec_from_dict(session.get("spec")), screw_unit="normalised", source="bench-journal",
        source_path=str(folder), extra={"journal_records": len(records), "measurements": len(measures),
                                        "vna": session.get("vna"), "robot": session.get("robot")},
    )
    if out is not None:
        write_dataset(out, data)
        data.path = Path(out)
    return data
