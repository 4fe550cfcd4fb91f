"""Run folders: everything a run leaves behind, written so a crash or Ctrl-C keeps it readable.

Layout (``runs/<recipe-name>-<timestamp>/`` unless ``--out``)::

    recipe.toml      the fully resolved recipe (defaults filled in)
    run.json         versions (python, tunekit, torch, rsl-rl-lib, gymnasium, optuna, numpy, plugins),
                     seed, overrides, device, times, status, git commit
    metrics.jsonl    one JSON object per record, appended and flushed as training goes
    summary.json     final figures (written at the end)
    checkpoints/     agent state (atomic writes; ``latest.pt`` is the newest)
    plots/           figures

Every JSON file is replaced atomically (write to a temporary file, then ``os.replace``), and each
metrics line is flushed as it is written, so whatever the moment of the crash, each file parses
(``read_metrics`` skips a torn last line). A write that fails (a full disk) leaves the old file
whole, and the run ends in one ``WriteError`` (exit 1) naming the path and the free space; the
folder resumes from its last checkpoint once there is room.

A run folder may come from elsewhere: ``run.json`` and ``summary.json`` are read back through
their typed models (``RunInfo``, ``RunSummary``), and nothing is read or written through a
symbolic link inside the folder (``checkpoints/`` linked elsewhere would put the checkpoints there).
"""

from __future__ import annotations

import json
import os
import platform
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field

from tunekit.errors import TunekitError, WriteError
from tunekit.events import StopRun
from tunekit.limits import MAX_LINE_CHARS
from tunekit.records import DeviceName, ProcessId, Record, read_json_record, validate_record
from tunekit.safety import check_slug, confined, no_links, redact_argv, redact_text
from tunekit.writing import (json_default as _json_default, replace_atomically, save_tensors_atomic,  # noqa: F401
                             write_error, write_json_atomic, write_text_atomic, writing)

STATUS_RUNNING, STATUS_COMPLETED = "running", "completed"
STATUS_INTERRUPTED, STATUS_FAILED, STATUS_STOPPED = "interrupted", "failed", "stopped"


LIBRARIES = ("tunekit", "torch", "rsl-rl-lib", "gymnasium", "optuna", "numpy")
"""Distributions whose versions ``run.json`` records (under ``versions``, with ``python``)."""


def library_versions() -> dict[str, str | None]:
    """``{"python": "3.11.7", "tunekit": ..., "torch": "2.13.0+cpu", ...}``; None where not installed."""
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def now_iso() -> str:
    return datetime.now(timezone.utc).astimezone().isoformat(timespec="seconds")


def git_commit(cwd: Path | None = None) -> str | None:
    """The commit of the repository around ``cwd`` (None outside a repository)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


Status = Literal["running", "completed", "interrupted", "failed", "stopped"]


class Resume(Record):
    """One ``tunekit run --resume`` of a run (``run.json`` ``resumes``)."""

    at: str
    command: str | None = None
    versions: dict[str, str | None] = {}


class RunInfo(Record):
    """``run.json``: what a run is, where and how it ran, and how it ended (every key optional: older
    runs lack some)."""

    tunekit_version: str | None = None
    versions: dict[str, str | None] = Field({}, description="python and library versions (LIBRARIES)")
    plugins: dict[str, str | None] = Field({}, description="distribution -> version of the loaded plugins")
    recipe: str | None = None
    recipe_source: str | None = None
    seed: int | None = None
    overrides: list[str] = []
    device: DeviceName | None = None
    command: str | None = None
    host: str | None = None
    pid: ProcessId | None = None
    git_commit: str | None = None
    started: str | None = None
    ended: str | None = None
    status: Status | None = None
    resumes: list[Resume] = []
    error: str | None = None
    reason: str | None = None
    seconds: Annotated[float, Field(ge=0)] | None = None


class EvalSummary(Record):
    """The ``eval`` block of ``summary.json`` (``EvalResult.summary``); the figures not named here are kept as read."""

    success_rate: Annotated[float, Field(ge=0, le=1)] | None = None
    mean_steps: Annotated[float, Field(ge=0)] | None = None
    median_steps: Annotated[float, Field(ge=0)] | None = None
    mean_steps_all: Annotated[float, Field(ge=0)] | None = None
    episodes: Annotated[int, Field(ge=0)] | None = None
    max_steps: Annotated[int, Field(ge=1)] | None = None
    units: str | None = None
    num_units: Annotated[int, Field(ge=0)] | None = None
    seed: int | None = None


class TrainSummary(Record):
    """The ``train`` block of ``summary.json`` (``tunekit.experiment.summary.train_summary``)."""

    learns: bool | None = None
    env_steps: Annotated[int, Field(ge=0)] | None = None
    episodes: Annotated[int, Field(ge=0)] | None = None
    seconds: Annotated[float, Field(ge=0)] | None = None
    tests: Annotated[int, Field(ge=0)] | None = None


class RunSummary(Record):
    """``summary.json`` of a training, transfer or agent-less run."""

    agent: str | None = None
    filter: str | dict[str, Any] | None = None
    eval: EvalSummary | None = None
    train: TrainSummary | None = None
    plots: list[str] | None = None
    results: dict[str, dict[str, Any]] | None = Field(None, description="a transfer run's row per mapping")


#: what a run folder holds, and how messages name each entry
RUN_FILES = {"run.json": "run.json", "recipe.toml": "recipe file", "metrics.jsonl": "metrics file",
             "summary.json": "summary file", "observation.pt": "observation fit", "checkpoints": "checkpoint folder",
             "plots": "plot folder"}


class RunFolder:
    """One run's folder on disk."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._metrics = None

    # -- creating and opening -----------------------------------------------------------------
    @classmethod
    def create(cls, name: str, root: str | Path = "runs", out: str | Path | None = None) -> "RunFolder":
        """A new, empty run folder: ``out`` if given (must not hold a run), else ``root/name-timestamp``."""
        if out is not None:
            path = Path(out)
            if (path / "run.json").exists():
                raise TunekitError(
                    f"--out {str(path)!r} already holds a run (run.json exists); choose another folder, "
                    f"or continue it with: tunekit run --resume {path}"
                )
        else:
            check_slug(name, "run name")
            stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
            path = confined(root, f"{name}-{stamp}", "run folder")
            suffix = 2
            while path.exists():
                path = Path(root) / f"{name}-{stamp}-{suffix}"
                suffix += 1
        with writing(path, "choose an --out folder on a file system with room"):
            path.mkdir(parents=True, exist_ok=True)
            folder = cls(path)
            folder.checkpoints_dir.mkdir(exist_ok=True)
            folder.plots_dir.mkdir(exist_ok=True)
        return folder

    @classmethod
    def open(cls, path: str | Path) -> "RunFolder":
        """An existing run folder (for --resume, eval, transfer); refused when it holds links (``inside``)."""
        path = Path(path)
        if not (path / "run.json").is_file():
            raise TunekitError(f"{str(path)!r} is not a tunekit run folder: it has no run.json")
        folder = cls(path)
        for name, what in RUN_FILES.items():
            folder.inside(name, what)
        return folder

    def inside(self, relative: str, what: str = "run folder entry") -> Path:
        """``path / relative``, refused (``UnsafeFileError``) where it or a folder on the way is a symbolic link."""
        return no_links(self.path, relative, what)

    @property
    def recipe_path(self) -> Path:
        return self.inside("recipe.toml", RUN_FILES["recipe.toml"])

    @property
    def checkpoints_dir(self) -> Path:
        return self.inside("checkpoints", RUN_FILES["checkpoints"])

    @property
    def plots_dir(self) -> Path:
        return self.inside("plots", RUN_FILES["plots"])

    @property
    def metrics_path(self) -> Path:
        return self.inside("metrics.jsonl", RUN_FILES["metrics.jsonl"])

    @property
    def info_path(self) -> Path:
        return self.inside("run.json", RUN_FILES["run.json"])

    @property
    def summary_path(self) -> Path:
        return self.inside("summary.json", RUN_FILES["summary.json"])

    # -- run.json --------------------------------------------------------------------------------
    def read_info(self) -> RunInfo:
        """``run.json`` parsed (an empty ``RunInfo`` where there is none); a ``RecordError`` names a bad field."""
        path = self.info_path
        if not path.exists():
            return RunInfo()
        return read_json_record(path, RunInfo, "run.json", hint="Is it a tunekit run folder? Repair the named keys, "
                                                               "or delete run.json and train anew")

    def update_info(self, **fields: Any) -> RunInfo:
        """Set ``fields`` in ``run.json`` (validated before it is written: the file stays a ``RunInfo``)."""
        path = self.info_path
        data = {**self.read_info().model_dump(mode="json", exclude_unset=True), **fields}
        info = validate_record(data, RunInfo, "run.json", path)
        write_json_atomic(path, data)
        return info

    def running_process(self) -> tuple[str, int | None]:
        """Whether a ``running`` status is true: ``("alive", pid)``, ``("stale", pid)`` or ``("not-running", None)``.

        A run killed with -9 (or by a power cut) never writes its end, so ``running`` stays; the
        process id and host in ``run.json`` tell a dead run from a live one on this machine. A run
        started on another host counts as alive: its process cannot be checked from here.
        """
        info = self.read_info()
        if info.status != STATUS_RUNNING:
            return "not-running", None
        if info.pid is None or info.host != socket.gethostname():
            return "alive", info.pid
        # this very process holds no run it could resume or evaluate: its own pid counts as gone
        return ("alive" if info.pid != os.getpid() and _process_alive(info.pid) else "stale"), info.pid

    def stale_note(self) -> str | None:
        """A sentence for a run whose ``running`` status outlived its process (None otherwise)."""
        state, pid = self.running_process()
        if state != "stale":
            return None
        return (f"run {str(self.path)!r} says 'running', but its process {pid} is gone (killed or crashed), so it "
                f"stopped at its last checkpoint; continue it with: tunekit run --resume {self.path}")

    # -- metrics ---------------------------------------------------------------------------------
    def log(self, record: dict[str, Any]) -> None:
        """Append one record to metrics.jsonl and flush it to the OS."""
        path = self.metrics_path
        with writing(path):
            if self._metrics is None:
                self._metrics = open(path, "a", encoding="utf-8")
            self._metrics.write(json.dumps(record, default=_json_default) + "\n")
            self._metrics.flush()

    def read_metrics(self) -> list[dict[str, Any]]:
        """All complete records (a torn last line from a crash is skipped), read line by line."""
        path = self.metrics_path
        if not path.exists():
            return []
        records = []
        with open(path, "rb") as handle:
            while line := handle.readline(MAX_LINE_CHARS + 1):
                if len(line) > MAX_LINE_CHARS:  # no row tunekit writes is this long: skip it, to its end
                    while line and not line.endswith(b"\n"):
                        line = handle.readline(MAX_LINE_CHARS + 1)
                    continue
                try:
                    record = json.loads(line.decode("utf-8", errors="replace"))
                except (json.JSONDecodeError, RecursionError):
                    continue
                if isinstance(record, dict):  # a damaged line is skipped like a torn one
                    records.append(record)
        return records

    def truncate_metrics(self, keep) -> None:
        """Rewrite metrics.jsonl keeping the records for which ``keep(record)`` is true (resume)."""
        records = [r for r in self.read_metrics() if keep(r)]
        self.close()

        def write(handle) -> None:
            for record in records:
                handle.write(json.dumps(record, default=_json_default) + "\n")

        replace_atomically(self.metrics_path, write, mode="w")

    def write_summary(self, summary: dict[str, Any]) -> None:
        write_json_atomic(self.summary_path, summary)

    def read_summary(self) -> RunSummary | None:
        """``summary.json`` parsed (None before the run finished); a ``RecordError`` names a bad field."""
        path = self.summary_path
        return read_json_record(path, RunSummary, "summary.json") if path.exists() else None

    # -- checkpoints -----------------------------------------------------------------------------
    def save_checkpoint(self, state: dict[str, Any], tag: str) -> Path:
        """Save ``state`` as ``checkpoints/<tag>.pt`` atomically and point ``LATEST`` at it.

        A failed write (a full disk) leaves the earlier checkpoint and ``LATEST`` as they were.
        """
        folder = self.checkpoints_dir
        with writing(folder):
            folder.mkdir(exist_ok=True)
        target = self.inside(f"checkpoints/{tag}.pt", "checkpoint")
        save_tensors_atomic(target, state)
        write_text_atomic(self.inside("checkpoints/LATEST", "checkpoint pointer"), target.name + "\n")
        return target

    def latest_checkpoint(self) -> Path | None:
        pointer = self.inside("checkpoints/LATEST", "checkpoint pointer")
        if pointer.is_file():
            try:
                name = pointer.read_text(encoding="utf-8").strip()
            except (OSError, UnicodeDecodeError):
                raise TunekitError(f"{str(pointer)!r} is not a text file naming a checkpoint; delete it or "
                                   "write the name of a file in checkpoints/ into it") from None
            # A run folder may come from someone else: LATEST names a file of this folder, nothing more.
            target = confined(self.checkpoints_dir, name, f"checkpoint named by {str(pointer)!r}:")
            target = self.inside(str(target.relative_to(self.path)), "checkpoint")
            if target.is_file():
                return target
        return None

    def policy_checkpoint(self) -> Path | None:
        """The checkpoint of the trained policy: ``final.pt`` of a finished run, else the latest periodic one."""
        final = self.inside("checkpoints/final.pt", "checkpoint")
        return final if final.is_file() else self.latest_checkpoint()

    def close(self) -> None:
        if self._metrics is not None:
            handle, self._metrics = self._metrics, None
            with writing(self.path / "metrics.jsonl"):
                handle.close()

    def _close_quietly(self) -> None:
        """``close``, where a failing flush (a full disk) must not hide the error that ended the run."""
        try:
            self.close()
        except (OSError, TunekitError):
            pass

    # -- the life of a run -----------------------------------------------------------------------
    def start(self, recipe, versions: dict[str, str], device: str, resumed: bool = False) -> None:
        """Write recipe.toml and run.json (status running)."""
        if not resumed:
            write_text_atomic(self.recipe_path, recipe.to_toml())
            self.update_info(
                tunekit_version=versions.get("tunekit"),
                versions=library_versions(),
                plugins=versions,
                recipe=recipe.name,
                recipe_source=str(recipe.path) if recipe.path else None,
                seed=recipe.seed,
                overrides=[redact_text(o) for o in recipe.overrides],
                device=device,
                command=" ".join(redact_argv(sys.argv)),
                host=socket.gethostname(),
                pid=os.getpid(),
                git_commit=git_commit(Path(recipe.path).parent if recipe.path else None),
                started=now_iso(),
                ended=None,
                status=STATUS_RUNNING,
                resumes=[],
            )
        else:
            info = self.read_info()
            resumes = [*(r.model_dump(mode="json", exclude_unset=True) for r in info.resumes),
                       {"at": now_iso(), "command": " ".join(redact_argv(sys.argv)), "versions": library_versions()}]
            self.update_info(status=STATUS_RUNNING, ended=None, error=None, resumes=resumes, device=device,
                             host=socket.gethostname(), pid=os.getpid())

    def discard_unstarted(self) -> None:
        """Remove what ``create`` and a failed ``start`` left: empty folders, a partial recipe.toml and run.json."""
        for name in ("run.json", "recipe.toml"):
            (self.path / name).unlink(missing_ok=True)
        for folder in (self.path / "checkpoints", self.path / "plots", self.path):
            try:
                folder.rmdir()
            except OSError:  # not empty (an --out folder with the user's files) or already gone
                pass

    def _mark(self, **fields: Any) -> bool:
        """``update_info(**fields)`` at the end of a run; False where run.json cannot be written (a full disk).

        The run's own error is the one to report then: run.json keeps ``running`` with this process's id,
        which ``running_process`` tells from a live run once the process is gone, so --resume still works.
        """
        try:
            self.update_info(**fields)
        except (OSError, TunekitError):
            return False
        return True

    def resume_hint(self) -> str:
        return (f"The run folder keeps its last checkpoint: free some space, then continue the run with: "
                f"tunekit run --resume {self.path}")

    @contextmanager
    def recording(self):
        """Mark the run completed, interrupted (Ctrl-C, SIGTERM), stopped (``StopRun``) or failed.

        A failed write (``OSError``, ``WriteError``: a full disk) ends the run in one ``WriteError`` that
        names the path, the free space and how to resume.
        """
        previous = signal.getsignal(signal.SIGTERM)

        def _terminate(signum, frame):
            raise KeyboardInterrupt(f"signal {signum}")

        in_main = _in_main_thread()
        if in_main:
            signal.signal(signal.SIGTERM, _terminate)
        started = time.time()
        try:
            yield self
        except StopRun as exc:
            self._close_quietly()
            self._mark(status=STATUS_STOPPED, ended=now_iso(), reason=str(exc))
            raise
        except KeyboardInterrupt:
            self._close_quietly()
            self._mark(status=STATUS_INTERRUPTED, ended=now_iso(), seconds=round(time.time() - started, 3))
            raise
        except (OSError, WriteError) as exc:
            self._close_quietly()
            error = exc if isinstance(exc, WriteError) else write_error(exc, exc.filename or self.path)
            self._mark(status=STATUS_FAILED, ended=now_iso(), error=redact_text(f"WriteError: {error}"))
            raise WriteError(f"{error}. {self.resume_hint()}", error.path, error.free_bytes, error.os_error) from None
        except BaseException as exc:
            self._close_quietly()
            self._mark(status=STATUS_FAILED, ended=now_iso(), error=redact_text(f"{type(exc).__name__}: {exc}"))
            raise
        else:
            try:
                self.close()
                self.update_info(status=STATUS_COMPLETED, ended=now_iso(), error=None)
            except WriteError as exc:
                raise WriteError(f"{exc}. {self.resume_hint()}", exc.path, exc.free_bytes, exc.os_error) from None
        finally:
            if in_main:
                signal.signal(signal.SIGTERM, previous)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return False
    return True


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
