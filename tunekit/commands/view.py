"""``tunekit view [RUN_DIR|JOURNAL]``, and the ``--view`` options of ``tunekit apply`` and ``tunekit run``."""

from __future__ import annotations

import contextlib

import click

from tunekit.view.defaults import DEFAULT_HOST, DEFAULT_PORT


def view_options(command):
    """``--view``, ``--view-host``, ``--view-port`` for a command that can be watched."""
    command = click.option("--view-port", type=click.IntRange(0, 65535), default=DEFAULT_PORT, show_default=True,
                           help="port of the --view page (0: a free one)")(command)
    command = click.option("--view-host", default=DEFAULT_HOST, show_default=True,
                           help="address the --view page listens on; anything but 127.0.0.1 lets other machines read it")(command)
    return click.option("--view", "view", is_flag=True,
                        help="serve a live, read-only page while it runs: the trace against the spec, the screws, the "
                             "steps; for training, the curves and tests")(command)


def watched_by_page(view: bool, host: str, port: int, console):
    """The live page when ``view``, else nothing; its address is printed before anything moves."""
    if not view:
        return contextlib.nullcontext()
    from tunekit.view.live import live_view

    return live_view(host, port, console)


@click.command(name="view")
@click.argument("path", required=False, type=click.Path())
@click.option("--host", default=DEFAULT_HOST, show_default=True,
              help="address to listen on; anything but 127.0.0.1 lets other machines read the page")
@click.option("--port", type=click.IntRange(0, 65535), default=DEFAULT_PORT, show_default=True, help="port (0: a free one)")
@click.option("--open", "open_browser", is_flag=True, help="open the page in this machine's web browser")
def view_command(path, host, port, open_browser):
    """Show PATH on a local web page: a run folder (training curves, tests), an apply or production
    folder, or a bench journal; live while it is written, step by step once it is done.

    Without PATH: the newest run folder under runs/. Read-only: nothing is written, nothing moves.
    """
    from pathlib import Path

    from tunekit.commands.shared import err_console
    from tunekit.view.live import FolderView
    from tunekit.view.sources import ViewError

    if path is None:
        runs = sorted((p for p in Path("runs").glob("*") if p.is_dir()), key=lambda p: p.stat().st_mtime)
        if not runs:
            raise ViewError("no PATH given and no run folder under runs/; give a run folder, an apply or production "
                            "folder, or a bench journal")
        path = str(runs[-1])
    folder = FolderView(path, host, port)
    with folder:
        err_console.print(f"view of {path}: {folder.server.url}  (read-only; Ctrl-C stops the page)", highlight=False)
        if open_browser:
            import webbrowser

            webbrowser.open(folder.server.url)
        try:
            while not folder.server.stopping.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
