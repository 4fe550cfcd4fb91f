"""Typed records: every file tunekit writes and later reads back is parsed into a pydantic model.

A run folder, study folder or checkpoint may come from elsewhere, or be edited by hand. Reading it
back through its model (``RunInfo`` for ``run.json``, ``RunSummary`` for ``summary.json``, the
checkpoint's ``Checkpoint``, ``StudyInfo`` for ``study.json``) turns a wrong type, an out-of-range
value or a missing key into one ``RecordError`` paragraph naming the file and each bad field, and
nothing downstream ever sees an unchecked value.

Models are strict (``"5"`` is not an integer, ``true`` is not a number) and keep keys they do not
know (``extra="allow"``), so a newer tunekit's files still read and nothing is dropped on rewrite.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, TypeVar

import pydantic
from pydantic import AfterValidator, BaseModel, ConfigDict

from tunekit.errors import TunekitError
from tunekit.limits import MAX_JSON_BYTES, describe_bytes
from tunekit.settings import DEVICE_PATTERN, DEVICE_RULE

M = TypeVar("M", bound=BaseModel)

#: process ids are positive C ints; 0 and -1 address process groups, not one process
PID_RANGE = (1, 2**31 - 1)


class RecordError(TunekitError):
    """A file tunekit wrote earlier (run.json, a checkpoint, study.json) holds what tunekit never writes."""


class Record(BaseModel):
    """Base of the typed records: strict types, unknown keys kept."""

    model_config = ConfigDict(strict=True, extra="allow", protected_namespaces=())


def _device(value: str) -> str:
    if not DEVICE_PATTERN.match(value):
        raise ValueError(f"is not a torch device; {DEVICE_RULE}")
    return value


def _pid(value: int) -> int:
    low, high = PID_RANGE
    if not low <= value <= high:
        raise ValueError(f"is not a process id (an integer from {low} to {high})")
    return value


DeviceName = Annotated[str, AfterValidator(_device)]
ProcessId = Annotated[int, AfterValidator(_pid)]

_MESSAGES = {
    "int_type": "must be an integer", "int_parsing": "must be an integer",
    "float_type": "must be a number", "string_type": "must be text (a JSON string)",
    "bool_type": "must be true or false", "list_type": "must be a list", "tuple_type": "must be a list",
    "dict_type": "must be an object", "model_type": "must be an object", "missing": "is missing",
    "none_required": "must be null",
}


def problems_of(exc: pydantic.ValidationError, limit: int = 6) -> list[str]:
    """``key = value: what would be valid`` for each error of ``exc`` (at most ``limit``, then a count)."""
    out = []
    errors = exc.errors(include_url=False)
    for error in errors[:limit]:
        key = ".".join(str(part) for part in error["loc"]) or "the file"
        kind, ctx = error["type"], error.get("ctx") or {}
        if kind in _MESSAGES:
            text = _MESSAGES[kind]
        elif kind == "value_error":
            text = str(ctx.get("error", error["msg"]))
        elif kind == "literal_error":
            text = f"must be one of {ctx.get('expected')}"
        elif kind in ("greater_than_equal", "greater_than", "less_than_equal", "less_than"):
            sign = {"greater_than_equal": ">=", "greater_than": ">", "less_than_equal": "<=", "less_than": "<"}[kind]
            text = f"must be {sign} {next(iter(ctx.values()), '?')}"
        elif kind in ("too_short", "too_long"):
            text = error["msg"].replace("Input", "must").replace("should ", "")
        else:
            text = error["msg"]
        shown = "" if kind == "missing" else f" = {_shown(error.get('input'))}"
        out.append(f"{key}{shown} {text}")
    if len(errors) > limit:
        out.append(f"and {len(errors) - limit} more")
    return out


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def validate_record(data: Any, model: type[M], what: str, path: Path | str, hint: str = "") -> M:
    """``data`` parsed into ``model``, or a ``RecordError``: ``what 'path': key = value must be ...; hint``."""
    if not isinstance(data, dict):
        raise RecordError(f"{what} {str(path)!r} holds a {type(data).__name__}, not the object tunekit writes"
                          + (f"; {hint}" if hint else ""))
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as exc:
        raise RecordError(f"{what} {str(path)!r} is not what tunekit writes: " + "; ".join(problems_of(exc))
                          + (f". {hint}" if hint else "")) from None


def read_json_record(path: Path | str, model: type[M], what: str, hint: str = "") -> M:
    """The JSON file ``path`` parsed into ``model``; a ``RecordError`` naming the file and field otherwise.

    The file may hold at most ``MAX_JSON_BYTES``, in UTF-8; ``NaN`` and ``Infinity`` (which Python's
    ``json`` writes) are read as floats.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise RecordError(f"{what} {str(path)!r} holds {describe_bytes(size)}, more than the "
                              f"{describe_bytes(MAX_JSON_BYTES)} a tunekit record may have "
                              "(tunekit.limits.MAX_JSON_BYTES); it is not one tunekit wrote")
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordError(f"{what} {str(path)!r} is not UTF-8 text (byte {exc.object[exc.start:exc.start + 1]!r} at "
                          f"offset {exc.start}); it is not a file tunekit wrote") from None
    except OSError as exc:
        raise RecordError(f"{what} {str(path)!r} cannot be read ({exc.strerror or exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordError(f"{what} {str(path)!r} is not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
                          + (f"; {hint}" if hint else "")) from None
    except RecursionError:
        raise RecordError(f"{what} {str(path)!r} nests its values too deeply for a tunekit record") from None
    return validate_record(data, model, what, path, hint)
