"""What every command shares: the consoles, the installed plugins, a command's recipe, a run's summary.

``tunekit.cli`` and every module of ``tunekit.commands`` import these from here (the commands never
import ``tunekit.cli``, which registers them).
"""

from __future__ import annotations

from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from tunekit.safety import redact_text

console = Console()
err_console = Console(stderr=True)


def loaded_plugins():
    """The installed plugins, each one that failed to load warned about on stderr."""
    from tunekit.plugins import get_plugins

    plugins = get_plugins()
    plugins.registries  # noqa: B018  (record hook failures)
    for failure in plugins.failures:
        err_console.print(f"[yellow]warning:[/] {error_text(failure.message())}", highlight=False)
    return plugins


def error_text(error: BaseException | str) -> str:
    """An error for the console: secrets redacted, rich markup in user values shown literally."""
    return escape(redact_text(str(error)))


def load_command_recipe(recipe: str, overrides: tuple[str, ...]):
    """A command's RECIPE argument with its dotted ``key=value`` overrides, validated (plugins warned about)."""
    from tunekit.recipe import load_recipe

    return load_recipe(recipe, list(overrides), plugins=loaded_plugins())


def print_summary(summary: dict, path: Path) -> None:
    """A run's summary as a flat key/value table, and where its folder is."""
    flat = _flatten(summary)
    table = Table(title="result", show_header=False)
    for key, value in flat.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        table.add_row(key, str(value))
    console.print(table)
    console.print(f"run folder: {path}")


def _flatten(data: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        elif not isinstance(value, list):
            out[f"{prefix}{key}"] = value
    return out
