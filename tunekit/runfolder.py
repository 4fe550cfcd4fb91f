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
(``read_metrics`` skips a torn last line).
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
from typing import Any

from tunekit.errors import TunekitError
from tunekit.events import StopRun
from tunekit.safety import check_slug, confined, redact_argv, redact_text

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


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON so that ``path`` always holds either the old or the new content, whole."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=2, sort_keys=False, default=_json_default)
        handle.write("\n")
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def _json_default(value: Any):
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def git_commit(cwd: Path | None = None) -> str | None:
    """The commit of the repository around ``cwd`` (None outside a repository)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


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
        path.mkdir(parents=True, exist_ok=True)
        folder = cls(path)
        folder.checkpoints_dir.mkdir(exist_ok=True)
        folder.plots_dir.mkdir(exist_ok=True)
        return folder

    @classmethod
    def open(cls, path: str | Path) -> "RunFolder":
        """An existing run folder (for --resume, eval, transfer)."""
        path = Path(path)
        if not (path / "run.json").is_file():
            raise TunekitError(f"{str(path)!r} is not a tunekit run folder: it has no run.json")
        return cls(path)

    @property
    def recipe_path(self) -> Path:
        return self.path / "recipe.toml"

    @property
    def checkpoints_dir(self) -> Path:
        return self.path / "checkpoints"

    @property
    def plots_dir(self) -> Path:
        return self.path / "plots"

    @property
    def metrics_path(self) -> Path:
        return self.path / "metrics.jsonl"

    # -- run.json --------------------------------------------------------------------------------
    def read_info(self) -> dict[str, Any]:
        path = self.path / "run.json"
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {}
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise TunekitError(f"{path} is not valid JSON ({exc})") from None
        if not isinstance(info, dict):
            raise TunekitError(f"{path} holds a JSON {type(info).__name__}, not the object tunekit writes "
                           "(versions, seed, status); is it a tunekit run folder?")
        return info

    def update_info(self, **fields: Any) -> dict[str, Any]:
        info = self.read_info()
        info.update(fields)
        write_json_atomic(self.path / "run.json", info)
        return info

    def running_process(self) -> tuple[str, int | None]:
        """Whether a ``running`` status is true: ``("alive", pid)``, ``("stale", pid)`` or ``("not-running", None)``.

        A run killed with -9 (or by a power cut) never writes its end, so ``running`` stays; the
        process id and host in ``run.json`` tell a dead run from a live one on this machine. A run
        started on another host counts as alive: its process cannot be checked from here.
        """
        info = self.read_info()
        if info.get("status") != STATUS_RUNNING:
            return "not-running", None
        pid = info.get("pid")
        if not isinstance(pid, int) or isinstance(pid, bool) or info.get("host") != socket.gethostname():
            return "alive", pid if isinstance(pid, int) else None
        # this very process holds no run it could resume or evaluate: its own pid counts as gone
        return ("alive" if pid != os.getpid() and _process_alive(pid) else "stale"), pid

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
        if self._metrics is None:
            self._metrics = open(self.metrics_path, "a", encoding="utf-8")
        self._metrics.write(json.dumps(record, default=_json_default) + "\n")
        self._metrics.flush()

    def read_metrics(self) -> list[dict[str, Any]]:
        """All complete records (a torn last line from a crash is skipped)."""
        if not self.metrics_path.exists():
            return []
        records = []
        for line in self.metrics_path.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(record, dict):  # a damaged line is skipped like a torn one
                records.append(record)
        return records

    def truncate_metrics(self, keep) -> None:
        """Rewrite metrics.jsonl keeping the records for which ``keep(record)`` is true (resume)."""
        records = [r for r in self.read_metrics() if keep(r)]
        self.close()
        tmp = self.metrics_path.with_name(".metrics.jsonl.tmp")
        with open(tmp, "w", encoding="utf-8") as handle:
            for record in records:
                handle.write(json.dumps(record, default=_json_default) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, self.metrics_path)

    def write_summary(self, summary: dict[str, Any]) -> None:
        write_json_atomic(self.path / "summary.json", summary)

    def read_summary(self) -> dict[str, Any] | None:
        path = self.path / "summary.json"
        return json.loads(path.read_text(encoding="utf-8")) if path.exists() else None

    # -- checkpoints -----------------------------------------------------------------------------
    def save_checkpoint(self, state: dict[str, Any], tag: str) -> Path:
        """Save ``state`` as ``checkpoints/<tag>.pt`` atomically and point ``latest.pt`` at it."""
        import torch

        self.checkpoints_dir.mkdir(exist_ok=True)
        target = self.checkpoints_dir / f"{tag}.pt"
        tmp = target.with_name(f".{target.name}.tmp")
        torch.save(state, tmp)
        os.replace(tmp, target)
        latest_tmp = self.checkpoints_dir / ".latest.tmp"
        latest_tmp.write_text(target.name + "\n", encoding="utf-8")
        os.replace(latest_tmp, self.checkpoints_dir / "LATEST")
        return target

    def latest_checkpoint(self) -> Path | None:
        pointer = self.checkpoints_dir / "LATEST"
        if pointer.is_file():
            try:
                name = pointer.read_text(encoding="utf-8").strip()
            except (OSError, UnicodeDecodeError):
                raise TunekitError(f"{str(pointer)!r} is not a text file naming a checkpoint; delete it or "
                                   "write the name of a file in checkpoints/ into it") from None
            # A run folder may come from someone else: LATEST names a file of this folder, nothing more.
            target = confined(self.checkpoints_dir, name, f"checkpoint named by {str(pointer)!r}:")
            if target.is_file():
                return target
        return None

    def policy_checkpoint(self) -> Path | None:
        """The checkpoint of the trained policy: ``final.pt`` of a finished run, else the latest periodic one."""
        final = self.checkpoints_dir / "final.pt"
        return final if final.is_file() else self.latest_checkpoint()

    def close(self) -> None:
        if self._metrics is not None:
            self._metrics.close()
            self._metrics = None

    # -- the life of a run -----------------------------------------------------------------------
    def start(self, recipe, versions: dict[str, str], device: str, resumed: bool = False) -> None:
        """Write recipe.toml and run.json (status running)."""
        if not resumed:
            tmp = self.recipe_path.with_name(".recipe.toml.tmp")
            tmp.write_text(recipe.to_toml(), encoding="utf-8")
            os.replace(tmp, self.recipe_path)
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
            resumes = info.get("resumes", []) + [{"at": now_iso(), "command": " ".join(redact_argv(sys.argv)),
                                                  "versions": library_versions()}]
            self.update_info(status=STATUS_RUNNING, ended=None, error=None, resumes=resumes, device=device,
                             host=socket.gethostname(), pid=os.getpid())

    @contextmanager
    def recording(self):
        """Mark the run completed, interrupted (Ctrl-C, SIGTERM), stopped (``StopRun``) or failed."""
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
            self.close()
            self.update_info(status=STATUS_STOPPED, ended=now_iso(), reason=str(exc))
            raise
        except KeyboardInterrupt:
            self.close()
            self.update_info(status=STATUS_INTERRUPTED, ended=now_iso(), seconds=round(time.time() - started, 3))
            raise
        except BaseException as exc:
            self.close()
            self.update_info(status=STATUS_FAILED, ended=now_iso(), error=redact_text(f"{type(exc).__name__}: {exc}"))
            raise
        else:
            self.close()
            self.update_info(status=STATUS_COMPLETED, ended=now_iso(), error=None)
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
