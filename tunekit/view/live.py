"""Serving a view: of a procedure running in this process (``--view``), or of a folder (``tunekit view``)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from tunekit.errors import TunekitError
from tunekit.events import watching
from tunekit.view.feed import Feed
from tunekit.view.server import DEFAULT_HOST, DEFAULT_PORT, ViewServer
from tunekit.view.sources import open_source

#: how often a folder being written is read again, seconds
POLL_S = 0.25


@contextmanager
def live_view(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, console=None) -> Iterator[ViewServer]:
    """Serve what the procedure inside the block publishes; the page address is printed first.

    The server is up before the block starts (a port in use stops here, before anything moves).
    """
    feed = Feed().start()
    server = ViewServer(feed, host, port)
    try:
        server.start()
    except TunekitError:
        feed.stop()
        raise
    if console is not None:
        console.print(f"view: {server.url}  (read-only; Ctrl-C ends the run, not only the page)", highlight=False)
    try:
        with watching(feed.watch):
            yield server
    finally:
        server.stop()
        feed.stop()


class FolderView:
    """A view of ``path`` (``tunekit.view.sources.open_source``), read again every ``poll_s`` seconds.

    The first read happens in ``__init__``, so a damaged or unknown file is an error there, before
    anything is served.
    """

    def __init__(self, path: str | Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, poll_s: float = POLL_S):
        self.source = open_source(path)
        self.feed = Feed(loader=self.source.sweep)
        for kind, payload in self.source.poll():
            self.feed.apply(kind, payload)
        self.server = ViewServer(self.feed, host, port)
        self.poll_s = poll_s
        self.error: TunekitError | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._follow, name="tunekit-view-follow", daemon=True)

    def start(self) -> "FolderView":
        self.server.start()
        self._thread.start()
        return self

    def _follow(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                for kind, payload in self.source.poll():
                    self.feed.apply(kind, payload)
            except TunekitError as exc:  # shown on the page and kept; the files stay as they are
                self.error = exc
                self.feed.apply("view.status", {"status": "error", "text": str(exc)})
                return

    def stop(self) -> None:
        self._stop.set()
        self.server.stop()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
