"""A production run: ``tunekit apply RUN_DIR --bench BENCH.toml --units N`` tunes unit after unit.

The same trained policy tunes each unit exactly as a single ``apply`` does (guard band,
verification sweep, journal, resume). Between units a handler puts the next one on the bench:
the operator at a prompt, or a handler over its socket (``--handler``; ``tunekit bench serve``
serves one that mounts a different loopback unit per serial). Serials come from ``--serials``,
are numbered (``UNIT-0001`` ...) for ``--units N``, or are asked at a prompt.

The production folder (default ``RUN_DIR/production/<timestamp>``)::

    production.json          the batch: format, run, bench, serials started, status, yield
    units/<serial>/unit.json one record per finished unit: passed, final worst in-band return loss,
                             moves, seconds, the journal and the final Touchstone (paths in the folder)
    units/<serial>/apply/    that unit's apply folder (journal/, final.s2p, report.json, report.md)
    report.html              the batch for a quality engineer: yield, time per unit, the final traces

Every JSON file is written atomically (``tunekit.writing``), ``production.json`` before each unit
and after it, so a batch killed at any moment continues with ``--resume --out FOLDER``: finished
units are kept, the unit that was being tuned resumes its apply (when the handler still holds it;
otherwise it is mounted again and tuned anew in ``apply-2``, the first attempt kept).
"""

from __future__ import annotations

import datetime as _dt
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field

from tunekit.errors import TunekitError
from tunekit.events import publish, watched
from tunekit.hardware.errors import BenchConfigError, HardwareError
from tunekit.records import Record, read_json_record
from tunekit.safety import check_slug, no_links
from tunekit.writing import write_json_atomic, write_text_atomic, writing

PRODUCTION_FILE = "production.json"
PRODUCTION_FORMAT = "tunekit-production"
PRODUCTION_VERSION = 1
UNIT_FILE = "unit.json"
REPORT_HTML = "report.html"
BATCH_STATUSES = ("running", "completed", "interrupted", "fault", "refused", "stopped")


class UnitRecord(Record):
    """``units/<serial>/unit.json``: one tuned unit."""

    serial: str
    index: Annotated[int, Field(ge=0)]
    status: str
    passed: bool
    worst_return_loss_db: float | None = None
    margin_db: float | None = None
    steps: Annotated[int, Field(ge=0)]
    moves: Annotated[int, Field(ge=0)]
    seconds: Annotated[float, Field(ge=0)]
    apply: str
    journal: str
    touchstone: str | None = None
    handler: str | None = None
    finished_utc: str | None = None


class ProductionInfo(Record):
    """``production.json``: the batch as ``--resume`` and ``tunekit view`` read it back."""

    format: str
    format_version: int
    run: str
    bench: str
    planned: Annotated[int, Field(ge=1)] | None = None
    planned_serials: list[str] | None = None
    serials: list[str] = []
    status: Literal[BATCH_STATUSES]
    units_done: Annotated[int, Field(ge=0)] = 0
    units_passed: Annotated[int, Field(ge=0)] = 0
    yield_fraction: float | None = None
    seconds: Annotated[float, Field(ge=0)] = 0.0
    sessions: Annotated[int, Field(ge=0)] = 0


def read_production(folder: str | Path) -> ProductionInfo:
    """``production.json`` of ``folder``, typed; an unknown format or version is a ``RecordError``."""
    from tunekit.records import RecordError

    path = Path(folder) / PRODUCTION_FILE
    info = read_json_record(path, ProductionInfo, "production record",
                            hint="The file was edited or damaged, or a newer tunekit wrote it")
    if info.format != PRODUCTION_FORMAT or info.format_version != PRODUCTION_VERSION:
        raise RecordError(f"production record {str(path)!r} is format {info.format!r} version {info.format_version}; this "
                          f"tunekit reads {PRODUCTION_FORMAT!r} version {PRODUCTION_VERSION}. Open it with the tunekit "
                          "that wrote it")
    return info


def read_unit(folder: str | Path) -> UnitRecord:
    return read_json_record(Path(folder) / UNIT_FILE, UnitRecord, "unit record",
                            hint="The file was edited or damaged, or a newer tunekit wrote it")


@dataclass
class ProductionResult:
    folder: Path
    status: str
    units: list[UnitRecord] = field(default_factory=list)

    @property
    def passed(self) -> int:
        return sum(u.passed for u in self.units)


def serials_for(units: int | None, serials: list[str] | None, prefix: str = "UNIT") -> list[str] | None:
    """The planned serials: ``serials`` checked, or ``units`` numbered ones, or None (asked at a prompt)."""
    if serials:
        for serial in serials:
            check_slug(serial, "serial")
        duplicates = sorted({s for s in serials if serials.count(s) > 1})
        if duplicates:
            raise TunekitError(f"--serials: {', '.join(duplicates)} given more than once; each unit has its own serial")
        if units is not None and units != len(serials):
            raise TunekitError(f"--units {units} and {len(serials)} --serials disagree; give one of them")
        return list(serials)
    if units is not None:
        return [f"{prefix}-{i:04d}" for i in range(1, units + 1)]
    return None


def production(run_dir: str | Path, bench_path: str | Path, *, units: int | None = None, serials: list[str] | None = None,
               handler=None, ask: Callable[[str], str] | None = None, out: str | Path | None = None,
               resume: bool = False, max_steps: int | None = None, margin_db: float = 0.5, overrides=(),
               console=None, live: bool | None = None, accept_fixture: bool = False) -> ProductionResult:
    """Tune units one after the other (module docstring).

    Args:
        units, serials: how many units, or their serials (``serials_for``); neither: each serial is
            asked with ``ask`` and an empty answer ends the batch.
        handler: ``HandlerClient`` (or anything with ``mount(serial)`` and ``current()``); None: the
            operator, through ``ask``.
        ask: ``ask(prompt) -> answer`` for the operator (the CLI gives click's prompt).
    """
    from rich.console import Console

    from tunekit.procedures.apply import apply
    from tunekit.hardware.handler import OperatorHandler

    console = console or Console(stderr=True)
    if handler is None:
        if ask is None:
            raise TunekitError("a production run without --handler needs an operator to swap the units: run it on a "
                               "terminal, or give --handler socket://host:port")
        handler = OperatorHandler(ask)
    if out is None:
        out = no_links(run_dir, f"production/{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}", "production folder")
    out = Path(out)
    info = _start_batch(out, run_dir, bench_path, units, serials, resume)
    planned = info["planned_serials"]
    if planned is None and ask is None:
        raise TunekitError("give --units N or --serials A,B,C, or run on a terminal to be asked each unit's serial")
    done: list[UnitRecord] = [read_unit(out / "units" / s) for s in info["serials"] if (out / "units" / s / UNIT_FILE).exists()]
    started = time.perf_counter()
    seconds_before = info["seconds"]
    if watched():
        publish("production.start", {"title": str(out), "run": str(run_dir), "bench": str(bench_path),
                                     "planned": info["planned"], "out": str(out)})
        for record in done:
            publish("production.unit", record.model_dump())
    status = "running"
    try:
        index = len(done)
        while True:
            serial = _next_serial(info, planned, done, ask)
            if serial is None:
                break
            unit_folder = out / "units" / serial
            if serial not in info["serials"]:
                info["serials"].append(serial)
            _write_batch(out, info, done, seconds_before + time.perf_counter() - started)
            attempt, resume_unit = _attempt(unit_folder, handler, serial)
            if attempt is None:  # the apply finished before the record was written (a crash between them)
                attempt = _last_attempt(unit_folder)
            else:
                if not resume_unit:
                    detail = handler.mount(serial)
                    console.print(f"unit {index + 1}{'' if not info['planned'] else '/' + str(info['planned'])}: "
                                  f"{serial} mounted by {handler.describe}{(' (' + detail + ')') if detail else ''}",
                                  highlight=False)
                with writing(unit_folder, "free some space, then continue with --resume"):
                    unit_folder.mkdir(parents=True, exist_ok=True)
                apply(run_dir, bench_path, out=attempt, max_steps=max_steps, resume=resume_unit, overrides=overrides,
                      console=console, live=live, margin_db=margin_db, accept_fixture=accept_fixture)
            record = _unit_record(out, unit_folder, attempt, serial, index, handler)
            write_json_atomic(unit_folder / UNIT_FILE, record.model_dump())
            done.append(record)
            index += 1
            if watched():
                publish("production.unit", record.model_dump())
            console.print(f"{serial}: {'PASS' if record.passed else 'FAIL'} ({record.status}), worst in-band return loss "
                          f"{_fmt(record.worst_return_loss_db, '.2f')} dB, {record.moves} moves, {record.seconds:.1f} s",
                          highlight=False)
        status = "completed"
    except HardwareError:
        status = "fault"
        raise
    except BenchConfigError:
        status = "refused"
        raise
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        info["status"] = status if status != "running" else "fault"
        seconds = seconds_before + time.perf_counter() - started
        _write_batch(out, info, done, seconds)
        write_report(out, info, done)
        if watched():
            publish("production.end", {"status": info["status"], "units_done": len(done),
                                       "units_passed": sum(u.passed for u in done), "out": str(out),
                                       "report": str(out / REPORT_HTML)})
        if info["status"] != "completed":
            console.print(f"[yellow]continue the batch with:[/] tunekit apply {run_dir} --bench {bench_path} --out {out} "
                          "--resume", highlight=False)
    return ProductionResult(out, status, done)


def _start_batch(out: Path, run_dir, bench_path, units, serials, resume: bool) -> dict[str, Any]:
    path = out / PRODUCTION_FILE
    if resume:
        if not path.exists():
            raise TunekitError(f"--resume: {out} has no {PRODUCTION_FILE} to continue")
        info = read_production(out).model_dump()
        if info["status"] == "completed":
            raise TunekitError(f"{out}: this batch is complete ({info['units_done']} units); start another with a new --out")
        if units is not None or serials:
            planned = serials_for(units, serials)
            if planned != info["planned_serials"]:
                raise TunekitError(f"--resume {out}: the batch was started for {info['planned_serials'] or 'prompted serials'}; "
                                   "resume it without --units/--serials, or start another batch")
        info["sessions"] += 1
        info["status"] = "running"
        return info
    if path.exists() or (out / "units").exists():
        raise TunekitError(f"production folder {out} already holds a batch; continue it with --resume or pick another --out")
    planned = serials_for(units, serials)
    with writing(out, "free some space or choose another --out"):
        out.mkdir(parents=True, exist_ok=True)
    return {"format": PRODUCTION_FORMAT, "format_version": PRODUCTION_VERSION, "run": str(run_dir), "bench": str(bench_path),
            "planned": None if planned is None else len(planned), "planned_serials": planned, "serials": [],
            "status": "running", "units_done": 0, "units_passed": 0, "yield_fraction": None, "seconds": 0.0, "sessions": 1}


def _next_serial(info, planned, done, ask) -> str | None:
    finished = {u.serial for u in done}
    for serial in info["serials"]:  # a unit started and not finished (resume) comes first
        if serial not in finished:
            return serial
    if planned is not None:
        return next((s for s in planned if s not in finished), None)
    while True:
        answer = (ask("serial of the next unit (empty: end the batch)") or "").strip()
        if not answer:
            return None
        try:
            check_slug(answer, "serial")
        except TunekitError as exc:
            ask(f"{exc}; press Enter")
            continue
        if answer in finished:
            ask(f"unit {answer} was already tuned in this batch; press Enter")
            continue
        return answer


def _attempts(unit_folder: Path) -> list[Path]:
    found = [p for p in unit_folder.glob("apply*") if p.is_dir()]
    return sorted(found, key=lambda p: int(p.name.partition("-")[2] or 1))


def _last_attempt(unit_folder: Path) -> Path:
    return _attempts(unit_folder)[-1]


def _attempt(unit_folder: Path, handler, serial: str) -> tuple[Path | None, bool]:
    """Where to tune this unit and whether that resumes an apply: ``(None, False)`` when the last
    attempt already finished (only its record is missing)."""
    from tunekit.procedures.apply import REPORT, ApplyReport

    attempts = _attempts(unit_folder)
    if not attempts:
        return unit_folder / "apply", False
    last = attempts[-1]
    if not (last / REPORT).exists():  # killed before apply wrote anything it could resume from
        return (last, False) if not (last / "journal").exists() else (unit_folder / f"apply-{len(attempts) + 1}", False)
    report = read_json_record(last / REPORT, ApplyReport, "apply report")
    if report.status in ("tuned", "marginal", "budget"):
        return None, False
    if handler.current() == serial:
        return last, True
    return unit_folder / f"apply-{len(attempts) + 1}", False  # the unit left the bench: tune it anew


def _unit_record(out: Path, unit_folder: Path, attempt: Path, serial: str, index: int, handler) -> UnitRecord:
    from tunekit.procedures.apply import REPORT

    report = read_json_record(attempt / REPORT, _Report, "apply report")
    data = report.model_dump()
    verification = data.get("verification") or {}
    moves = sum(int(row.get("moves", 0) or 0) for row in data.get("history", []) if isinstance(row, dict))
    touchstone = data.get("final_touchstone")
    return UnitRecord(
        serial=serial, index=index, status=data["status"], passed=bool(data.get("passed", False)),
        worst_return_loss_db=verification.get("worst_return_loss_db", data.get("worst_return_loss_db")),
        margin_db=verification.get("margin_db", data.get("margin_db")), steps=int(data["steps"]), moves=moves,
        seconds=float(data.get("seconds", 0.0)), apply=str(attempt.relative_to(out)),
        journal=str((attempt / "journal").relative_to(out)),
        touchstone=None if touchstone is None else str((attempt / touchstone).relative_to(out)),
        handler=getattr(handler, "describe", None),
        finished_utc=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))


class _Report(Record):
    status: str
    steps: int
    seconds: float = 0.0


def _write_batch(out: Path, info: dict[str, Any], done: list[UnitRecord], seconds: float) -> None:
    info["units_done"] = len(done)
    info["units_passed"] = sum(u.passed for u in done)
    info["yield_fraction"] = info["units_passed"] / len(done) if done else None
    info["seconds"] = seconds
    write_json_atomic(out / PRODUCTION_FILE, info)


def _fmt(value, spec: str) -> str:
    return format(value, spec) if isinstance(value, int | float) and math.isfinite(value) else "n/a"


# -- the HTML report ------------------------------------------------------------------------------


def write_report(out: Path, info: dict[str, Any], units: list[UnitRecord]) -> Path:
    """``report.html``: yield, time per unit, one row per unit, the final S11 traces against the spec
    mask. One file, no script and nothing fetched (figures inline as SVG): it opens offline, prints,
    and goes by mail."""
    import html

    spec = _batch_spec(out, units)
    passed = sum(u.passed for u in units)
    seconds = [u.seconds for u in units]
    figures = _figures(out, units, spec)
    rows = []
    for u in units:
        links = [f'<a href="{html.escape(u.apply)}/report.md">report</a>']
        if u.touchstone:
            links.append(f'<a href="{html.escape(u.touchstone)}">{html.escape(Path(u.touchstone).name)}</a>')
        links.append(f'<a href="{html.escape(u.journal)}/journal.jsonl">journal</a>')
        rows.append(f"<tr class=\"{'pass' if u.passed else 'fail'}\"><td>{u.index + 1}</td><td>{html.escape(u.serial)}</td>"
                    f"<td>{'PASS' if u.passed else 'FAIL'}</td><td>{html.escape(u.status)}</td>"
                    f"<td>{_fmt(u.worst_return_loss_db, '.2f')}</td><td>{_fmt(u.margin_db, '+.2f')}</td><td>{u.steps}</td>"
                    f"<td>{u.moves}</td><td>{u.seconds:.1f}</td><td>{' '.join(links)}</td></tr>")
    spec_text = "" if spec is None else (f"S11 &le; -{spec['return_loss_db']:g} dB over {spec['passband_mhz'][0]:g}-"
                                         f"{spec['passband_mhz'][1]:g} MHz")
    yield_text = f"{passed} of {len(units)} ({100 * passed / len(units):.0f} %)" if units else "no unit finished"
    times = (f"mean {sum(seconds) / len(seconds):.1f} s, median {sorted(seconds)[len(seconds) // 2]:.1f} s, "
             f"max {max(seconds):.1f} s" if seconds else "n/a")
    body = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>tunekit production {html.escape(out.name)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; }} td, th {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }}
tr.fail td {{ background: #fde8e8; }} tr.pass td:nth-child(3) {{ color: #1a7f37; font-weight: bold; }}
tr.fail td:nth-child(3) {{ color: #b42318; font-weight: bold; }} dt {{ font-weight: bold; }} figure {{ margin: 1em 0; }}
</style></head><body>
<h1>Production batch {html.escape(out.name)}</h1>
<dl id="summary">
<dt>status</dt><dd id="status">{html.escape(info['status'])}</dd>
<dt>yield</dt><dd id="yield">{yield_text}</dd>
<dt>time per unit</dt><dd id="time-per-unit">{times}; whole batch {info.get('seconds', 0.0):.1f} s</dd>
<dt>spec</dt><dd>{spec_text}</dd>
<dt>policy</dt><dd><code>{html.escape(str(info['run']))}</code></dd>
<dt>bench</dt><dd><code>{html.escape(str(info['bench']))}</code></dd>
</dl>
{figures}
<table id="units"><thead><tr><th>#</th><th>serial</th><th>verdict</th><th>status</th><th>worst in-band RL dB</th>
<th>margin dB</th><th>steps</th><th>moves</th><th>seconds</th><th>files</th></tr></thead>
<tbody>
{chr(10).join(rows)}
</tbody></table>
<p>Written by tunekit {_version()} at {_dt.datetime.now().astimezone().isoformat(timespec='seconds')}.</p>
</body></html>
"""
    path = out / REPORT_HTML
    write_text_atomic(path, body)
    return path


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("tunekit")
    except PackageNotFoundError:
        return "(not installed)"


def _batch_spec(out: Path, units: list[UnitRecord]) -> dict[str, Any] | None:
    import json

    from tunekit.procedures.apply import REPORT

    for u in units:
        try:
            report = json.loads((out / u.apply / REPORT).read_text(encoding="utf-8"))
            return {"passband_mhz": report["spec"]["passband_mhz"], "return_loss_db": report["spec"]["return_loss_db"]}
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return None


def _figures(out: Path, units: list[UnitRecord], spec) -> str:
    """The final S11 of every unit against the spec mask, and the seconds per unit, as inline SVG."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if not units:
        return ""
    fig, (ax, bars) = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [3, 2]})
    unread = []
    for u in units:
        if u.touchstone is None:
            continue
        try:
            import skrf

            network = skrf.Network(str(out / u.touchstone))
        except (OSError, ValueError, IndexError):
            unread.append(u.serial)
            continue
        s11_db = 20 * np.log10(np.maximum(np.abs(network.s[:, 0, 0]), 1e-15))
        ax.plot(network.f / 1e6, s11_db, lw=0.9, color="#1f77b4" if u.passed else "#d62728", alpha=0.75)
    if spec is not None:
        low, high = spec["passband_mhz"]
        ax.hlines(-spec["return_loss_db"], low, high, colors="k", lw=1.6, label=f"spec -{spec['return_loss_db']:g} dB")
        ax.axvspan(low, high, color="0.92", zorder=0)
        ax.legend(loc="lower right", fontsize=8)
    ax.set(xlabel="MHz", ylabel="S11 dB", title="final sweeps (blue pass, red fail)")
    ax.grid(alpha=0.3)
    bars.bar(range(1, len(units) + 1), [u.seconds for u in units], color=["#1f77b4" if u.passed else "#d62728" for u in units])
    bars.set(xlabel="unit", ylabel="seconds", title="time per unit")
    fig.tight_layout()
    buffer = io.StringIO()
    fig.savefig(buffer, format="svg")
    plt.close(fig)
    svg = buffer.getvalue()
    svg = svg[svg.find("<svg"):]
    note = f"<p>Touchstone files that could not be read: {', '.join(unread)}</p>" if unread else ""
    return f'<figure id="traces">{svg}</figure>{note}'
