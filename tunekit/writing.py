"""Writing files so that a failed write leaves the old file whole and ends in one clear error.

A full disk, a quota or a read-only mount shows as an ``OSError`` deep inside a write; here it
becomes a ``WriteError`` (exit 1) naming the path and the free space on its file system, and the
temporary file of an atomic write is removed, so the target keeps its old content.

- ``replace_atomically(path, write)``: write a temporary file next to ``path``, fsync, rename over it;
- ``write_json_atomic``, ``write_text_atomic``, ``save_tensors_atomic``: the same for JSON, text and
  ``torch.save`` (through a Python file, so a full disk is an ``OSError``, not a torch enforce failure);
- ``writing(path)``: a block whose ``OSError`` becomes the ``WriteError`` of ``path``;
- ``check_free_space(path, needed)``: refuse a write of a known size before it starts.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tunekit.errors import WriteError
from tunekit.limits import describe_bytes

def free_bytes(path: str | Path) -> int | None:
    """Free bytes on the file system of ``path`` (of its nearest existing folder); None when unknown."""
    path = Path(path)
    for candidate in (path, *path.parents):
        try:
            return shutil.disk_usage(candidate).free
        except OSError:
            continue
    return None


def write_error(exc: OSError, path: str | Path, then: str = "") -> WriteError:
    """The ``WriteError`` of ``exc`` raised while writing ``path``: the path, the reason, the free space."""
    free = free_bytes(path)
    reason = exc.strerror or str(exc) or type(exc).__name__
    text = f"cannot write {str(path)!r}: {reason}"
    if free is not None:
        text += f"; {describe_bytes(free)} free on its file system"
    return WriteError(text + (f". {then}" if then else ""), str(path), free, exc)


@contextmanager
def writing(path: str | Path, then: str = "") -> Iterator[None]:
    """Turn an ``OSError`` of the block into the ``WriteError`` of ``path`` (``then``: what to do next)."""
    try:
        yield
    except OSError as exc:
        raise write_error(exc, exc.filename or path, then) from None


def check_free_space(path: str | Path, needed: int, what: str) -> None:
    """Refuse to start writing ``needed`` bytes to ``path`` where its file system has less room."""
    free = free_bytes(path)
    if free is not None and free < needed:
        raise WriteError(f"cannot write {what} {str(path)!r}: it needs about {describe_bytes(needed)}, and its file "
                         f"system has {describe_bytes(free)} free; free some space or write it elsewhere",
                         str(path), free)


def replace_atomically(path: str | Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    """``write(handle)`` into a temporary file next to ``path``, fsync it, rename it over ``path``.

    Whatever fails (a full disk, an error of ``write``), the temporary file is removed and ``path``
    keeps what it held; an ``OSError`` is raised as the ``WriteError`` of ``path``.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise write_error(exc, path) from None
        raise


def json_default(value: Any):
    """JSON for numpy and torch scalars (``.item()``) and paths."""
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON so that ``path`` always holds either the old or the new content, whole."""

    def write(handle) -> None:
        json.dump(data, handle, indent=2, sort_keys=False, default=json_default)
        handle.write("\n")

    replace_atomically(path, write, mode="w")


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    replace_atomically(path, lambda handle: handle.write(text), mode="w")


def save_tensors_atomic(path: str | Path, state: Any) -> None:
    """``torch.save(state)`` to ``path`` atomically."""
    import torch

    replace_atomically(path, lambda handle: torch.save(state, handle))
