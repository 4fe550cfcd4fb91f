"""Errors that tunekit reports to a person: one paragraph, naming the file, key or value."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class TunekitError(Exception):
    """Base class of every error tunekit reports without a traceback.

    ``exit_code`` is what the CLI returns: 2 for invalid input, 1 for a failure during a run.
    """

    exit_code = 2


class RecipeError(TunekitError):
    """A recipe (file, ``extends`` chain or override) is invalid; holds every problem found."""

    def __init__(self, problems: list[str], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        where = f" in {source}" if source else ""
        if len(self.problems) == 1:
            text = f"Invalid recipe{where}: {self.problems[0]}"
        else:
            lines = "\n".join(f"  - {p}" for p in self.problems)
            text = f"Invalid recipe{where}: {len(self.problems)} problems\n{lines}"
        super().__init__(text)


class ParameterProblems(TunekitError):
    """A component's parameters that do not fit together, found when it is built; holds every problem,
    each ``"<table>.<key>: message"`` (or a message about the whole table).

    A component kind subclasses it with the ``kind`` that heads the message (``FilterParameterProblems``).
    Built from a recipe, the problems are reported as the recipe's, with their file and line.
    """

    kind = "component"
    table = "component"

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        if len(self.problems) == 1:
            text = f"{self.table} ({self.kind}): {self.problems[0]}"
        else:
            text = f"{self.table} ({self.kind}): {len(self.problems)} problems\n" + "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(text)


class UnknownComponentError(TunekitError):
    """A component name that no installed plugin registered."""

    def __init__(self, kind: str, name: str, installed: Iterable[str], note: str = ""):
        installed = sorted(installed)
        self.kind, self.name, self.installed = kind, name, installed
        super().__init__(unknown_name_message(f"{kind} kind", name, installed) + note)


class DuplicateComponentError(TunekitError):
    """Two plugins registered the same component name."""


class PluginError(TunekitError):
    """A plugin failed to import or to register its components."""


class RunError(TunekitError):
    """A run could not be started, resumed or finished."""

    exit_code = 1


class WriteError(TunekitError):
    """A file could not be written (disk full, quota, read-only): names the path and the free space.

    Attributes:
        path: the file that could not be written.
        free_bytes: free space on its file system when the write failed (None when unknown).
        os_error: the ``OSError`` behind it (None for a write refused before it started).
    """

    exit_code = 1

    def __init__(self, message: str, path: str | None = None, free_bytes: int | None = None,
                 os_error: OSError | None = None):
        super().__init__(message)
        self.path, self.free_bytes, self.os_error = path, free_bytes, os_error


def closest(name: str, choices: Iterable[str]) -> str | None:
    """The closest of ``choices`` to ``name``, or None when nothing is near."""
    matches = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.5)
    return matches[0] if matches else None


def unknown_name_message(what: str, name: str, installed: Iterable[str]) -> str:
    """``unknown <what> 'name'; did you mean 'x'? installed: a, b, c``."""
    installed = sorted(installed)
    text = f"unknown {what} {name!r}"
    suggestion = closest(name, installed)
    if suggestion:
        text += f"; did you mean {suggestion!r}?"
    text += " Installed: " + (", ".join(installed) if installed else "none") + "."
    return text
