"""What ``tunekit view PATH`` reads: a run folder, an apply folder, a production folder or a bench
journal, turned into the same events a live procedure publishes, and followed while it grows.

Each source's ``poll()`` returns the events since the previous call: the files are read from
where the last poll stopped (a line still being written waits for the next poll), so a folder that
another process is writing is shown live, and a finished one replays. Traces are read from the
journal's Touchstone files only when the page asks for them (``sweep(index)``), so a journal of
20,000 steps opens as fast as its scalars parse.

Everything read is checked: a journal's lines against ``JournalRecord`` and its format version, a
report or production record against its typed model. A file that fails is a ``ViewError`` naming
the file (and the line); nothing is written anywhere.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tunekit.errors import TunekitError
from tunekit.hardware.journal import FORMAT, FORMAT_VERSION, JOURNAL_FILE, JournalRecord
from tunekit.limits import MAX_LINE_CHARS
from tunekit.records import RecordError, read_json_record, validate_record
from tunekit.safety import confined

Event = tuple[str, dict[str, Any]]


class ViewError(TunekitError):
    """What ``tunekit view`` was given cannot be shown (a damaged or unknown file, a port in use)."""


class JsonlTail:
    """The complete lines of a JSON-lines file, read on from where the last ``read()`` stopped.

    A last line without its newline is held back until it is complete (a writer mid-line); a line
    that is not JSON with complete lines after it is a ``ViewError`` naming the file and the line.
    """

    def __init__(self, path: Path, what: str):
        self.path, self.what = Path(path), what
        self.offset, self.line_number = 0, 0

    def read(self) -> list[tuple[int, Any]]:
        try:
            with open(self.path, "rb") as handle:
                handle.seek(self.offset)
                data = handle.read()
        except FileNotFoundError:
            return []
        except OSError as exc:
            raise ViewError(f"{self.what} {str(self.path)!r} cannot be read ({exc.strerror or exc})") from None
        end = data.rfind(b"\n")
        if end < 0:
            return []
        lines = data[: end + 1].split(b"\n")[:-1]
        out = []
        for k, raw in enumerate(lines):
            self.line_number += 1
            if len(raw) > MAX_LINE_CHARS:
                raise ViewError(f"{self.what} {str(self.path)!r} line {self.line_number} is longer than "
                                f"{MAX_LINE_CHARS} characters; it is not a file tunekit wrote")
            if not raw.strip():
                continue
            try:
                out.append((self.line_number, json.loads(raw.decode("utf-8"))))
            except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
                raise ViewError(f"{self.what} {str(self.path)!r} line {self.line_number} is not valid JSON: the file "
                                "was edited or damaged. Nothing was changed; the lines before it are intact") from None
        self.offset += end + 1
        return out


class JournalSource:
    """A bench journal folder (``journal.jsonl`` + ``touchstone/``): sessions, sweeps, steps, faults."""

    def __init__(self, folder: Path, title: str | None = None):
        self.folder = Path(folder)
        self.path = self.folder / JOURNAL_FILE
        if not self.path.is_file():
            raise ViewError(f"bench journal {str(self.path)!r} does not exist")
        self.title = title or str(self.folder)
        self.tail = JsonlTail(self.path, "bench journal")
        self.touchstones: list[str | None] = []
        self.sweep_fields: list[dict[str, Any]] = []
        self.spec: dict[str, Any] | None = None
        self.started = False
        self.after_session, self.last_step = False, 0

    def poll(self) -> list[Event]:
        events: list[Event] = []
        records = self.tail.read()
        for number, data in records:
            record = validate_record(data, JournalRecord, f"line {number} of bench journal", self.path,
                                     "The file was edited or damaged, or a newer tunekit wrote it")
            kind = record.type
            if kind == "session":
                self._session(data, number)
                self.after_session = True
                if not self.started:
                    events.append(("journal.start", self._meta(data)))
                    self.started = True
            elif kind == "measure":
                if data.get("touchstone") is not None:
                    confined(self.folder, data["touchstone"], f"bench journal {str(self.path)!r} line {number}: touchstone")
                fields = {"seq": data.get("seq"), "positions": data.get("positions"), "margin_db": data.get("margin_db"),
                          "worst_return_loss_db": data.get("worst_return_loss_db"), "time_utc": data.get("time_utc")}
                if self.after_session:  # the sweep a session starts from: the steps made so far
                    fields["step"], self.after_session = self.last_step, False
                self.touchstones.append(data.get("touchstone"))
                self.sweep_fields.append(fields)
                events.append(("journal.sweep", {**fields, "trace": None, "lazy": True}))
            elif kind == "note" and data.get("text") == "apply step":
                if isinstance(data.get("step"), int):
                    self.last_step = data["step"]
                events.append(("journal.step", data))
            elif kind == "note" and data.get("text") == "verification sweep":
                events.append(("journal.status", {"status": "verified", "text": "verification sweep",
                                                  "margin_db": data.get("margin_db")}))
            elif kind == "fault":
                events.append(("journal.status", {"status": "fault", "text": f"{data.get('error')}: {data.get('message')}"}))
        # the newest sweep's trace is read now (the live view shows it); older ones when asked
        for i, (kind, payload) in enumerate(events):
            if kind == "journal.sweep" and all(k != "journal.sweep" for k, _ in events[i + 1:]):
                events[i] = (kind, {**payload, **(self.sweep(len(self.touchstones) - 1) or {}), "lazy": False})
        return events

    def _session(self, data: dict[str, Any], number: int) -> None:
        if data.get("format", FORMAT) != FORMAT or data.get("format_version", FORMAT_VERSION) != FORMAT_VERSION:
            raise ViewError(f"bench journal {str(self.path)!r} line {number}: format {data.get('format')!r} version "
                            f"{data.get('format_version')!r}; this tunekit reads {FORMAT!r} version {FORMAT_VERSION}. "
                            "Open it with the tunekit that wrote it")
        spec = data.get("spec")
        if spec is not None:
            try:
                low, high = (float(v) for v in spec["passband_mhz"])
                self.spec = {"passband_mhz": [low, high], "return_loss_db": float(spec["return_loss_db"])}
            except (KeyError, TypeError, ValueError):
                raise ViewError(f"bench journal {str(self.path)!r} line {number}: its spec {spec!r} is not the "
                                "passband_mhz and return_loss_db tunekit writes") from None

    def _meta(self, data: dict[str, Any]) -> dict[str, Any]:
        return {"title": self.title, "spec": self.spec, "screw_names": data.get("screw_names"),
                "screw_low": data.get("screw_low"), "screw_high": data.get("screw_high"), "source": str(self.path),
                "dry_run": data.get("dry_run")}

    def sweep(self, index: int) -> dict[str, Any] | None:
        """The trace of measurement ``index`` from its Touchstone file (None when it has none)."""
        if not 0 <= index < len(self.touchstones) or self.touchstones[index] is None:
            return None
        import numpy as np

        from tunekit.events import trace_payload

        path = confined(self.folder, self.touchstones[index], f"bench journal {str(self.path)!r}: touchstone")
        try:
            network = _read_touchstone(path)
        except (OSError, ValueError, IndexError) as exc:
            raise ViewError(f"Touchstone file {str(path)!r} of bench journal {str(self.path)!r} cannot be read "
                            f"({type(exc).__name__}: {exc}); the file is damaged or missing") from None
        f, s = network
        s21 = s[:, 1, 0] if s.shape[1] > 1 else None
        passband = None if self.spec is None else self.spec["passband_mhz"]
        return {"index": index, **self.sweep_fields[index],
                "trace": trace_payload(np.asarray(f) / 1e6, s[:, 0, 0], s21, passband)}


def _read_touchstone(path: Path):
    import skrf

    network = skrf.Network(str(path))
    return network.f, network.s


class ApplySource:
    """An apply output folder: ``report.json`` (run, spec, budget, verdict) and its ``journal/``."""

    def __init__(self, folder: Path):
        from tunekit.procedures.apply import REPORT

        self.folder = Path(folder)
        self.report_path = self.folder / REPORT
        self.journal = JournalSource(self.folder / "journal", title=str(self.folder))
        self._mtime = None
        self.report = self._read_report()

    def _read_report(self) -> dict[str, Any]:
        from tunekit.procedures.apply import ApplyReport

        report = read_json_record(self.report_path, ApplyReport, "apply report",
                                  hint="The file was edited or damaged, or a newer tunekit wrote it")
        return report.model_dump()

    def poll(self) -> list[Event]:
        events = []
        for kind, payload in self.journal.poll():
            if kind == "journal.start":
                spec = self.report.get("spec") or payload.get("spec")
                payload = {**payload, "spec": spec, "budget": self.report.get("budget"), "run": self.report.get("run"),
                           "agent": self.report.get("agent"), "guard_band_db": self.report.get("guard_band_db")}
            events.append((kind, payload))
        try:
            mtime = self.report_path.stat().st_mtime_ns
        except OSError:
            mtime = None
        if mtime != self._mtime:
            self._mtime = mtime
            self.report = self._read_report()
            if self.report.get("status") not in (None, "running"):
                events.append(("apply.end", {k: self.report.get(k) for k in (
                    "status", "steps", "seconds", "margin_db", "worst_return_loss_db", "passed", "error", "resume")}))
        return events

    def sweep(self, index: int):
        return self.journal.sweep(index)


class RunSource:
    """A training run folder: ``run.json`` and ``metrics.jsonl`` (episode and test rows)."""

    def __init__(self, folder: Path):
        from tunekit.runfolder import RunInfo

        self.folder = Path(folder)
        info_path = self.folder / "run.json"
        self.info = read_json_record(info_path, RunInfo, "run file",
                                     hint="The file was edited or damaged, or a newer tunekit wrote it") if info_path.exists() else None
        self.tail = JsonlTail(self.folder / "metrics.jsonl", "metrics file")
        self.started = False

    def poll(self) -> list[Event]:
        events: list[Event] = []
        if not self.started:
            self.started = True
            events.append(("train.start", {"title": str(self.folder), "run": str(self.folder),
                                           "recipe": self.info.recipe if self.info else None}))
        for number, row in self.tail.read():
            if not isinstance(row, dict) or not isinstance(row.get("type"), str):
                raise ViewError(f"metrics file {str(self.tail.path)!r} line {number} holds no row tunekit writes "
                                "(an object with a 'type'); the file was edited or damaged")
            events.append(("train.row", row))
        return events

    def sweep(self, index: int):
        return None


class ProductionSource:
    """A production folder: ``production.json``, one ``units/<serial>/unit.json`` per finished unit,
    and the apply folder of the unit being tuned."""

    def __init__(self, folder: Path):
        from tunekit.procedures.production import PRODUCTION_FILE

        self.folder = Path(folder)
        self.path = self.folder / PRODUCTION_FILE
        self.info = self._read()
        self.seen: dict[str, Any] = {}
        self.current: ApplySource | None = None
        self.current_name: str | None = None
        self.started = False
        self.ended: str | None = None

    def _read(self):
        from tunekit.procedures.production import read_production

        return read_production(self.folder)

    def poll(self) -> list[Event]:
        from tunekit.procedures.production import read_unit

        events: list[Event] = []
        self.info = self._read()
        if not self.started:
            self.started = True
            events.append(("production.start", {"title": str(self.folder), "run": self.info.run, "bench": self.info.bench,
                                                "planned": self.info.planned}))
        for serial in self.info.serials:
            unit_folder = self.folder / "units" / serial
            record = read_unit(unit_folder) if (unit_folder / "unit.json").exists() else None
            if record is not None and self.seen.get(serial) != record.model_dump():
                self.seen[serial] = record.model_dump()
                events.append(("production.unit", record.model_dump()))
        apply_folder = self._current_apply()
        if apply_folder is not None and apply_folder != self.current_name:
            self.current_name, self.current = apply_folder, ApplySource(Path(apply_folder))
        if self.current is not None:
            events += self.current.poll()
        if self.info.status != "running" and self.ended != self.info.status:
            self.ended = self.info.status
            events.append(("production.end", {"status": self.info.status, "units_done": self.info.units_done, "units_passed": self.info.units_passed}))
        return events

    def _current_apply(self) -> str | None:
        for serial in reversed(self.info.serials):
            unit_folder = self.folder / "units" / serial
            attempts = sorted(unit_folder.glob("apply*"), key=lambda p: p.name)
            for attempt in reversed(attempts):
                if (attempt / "report.json").exists() and (attempt / "journal" / JOURNAL_FILE).exists():
                    return str(attempt)
        return None

    def sweep(self, index: int):
        return None if self.current is None else self.current.sweep(index)


def open_source(path: str | Path):
    """The source of ``path``, by what it holds; a ``ViewError`` saying what it looked for otherwise."""
    path = Path(path)
    if not path.exists():
        raise ViewError(f"{str(path)!r} does not exist; give a run folder, an apply or production folder, or a bench journal")
    if path.is_file():
        if path.name == JOURNAL_FILE:
            return JournalSource(path.parent)
        raise ViewError(f"{str(path)!r} is a file tunekit view does not open; give a run folder, an apply or production "
                        f"folder, a bench journal folder or its {JOURNAL_FILE}")
    try:
        if (path / "production.json").exists():
            return ProductionSource(path)
        if (path / "report.json").exists() and (path / "journal").is_dir():
            return ApplySource(path)
        if (path / JOURNAL_FILE).exists():
            return JournalSource(path)
        if (path / "metrics.jsonl").exists() or (path / "run.json").exists():
            return RunSource(path)
    except RecordError as exc:
        raise ViewError(str(exc)) from None
    raise ViewError(f"{str(path)!r} holds none of what tunekit view opens: a run folder (run.json, metrics.jsonl), an "
                    f"apply folder (report.json and journal/), a production folder (production.json) or a bench journal "
                    f"({JOURNAL_FILE})")
