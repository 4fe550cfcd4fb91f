"""The view's web server: Python's ``http.server`` (threaded) with Server-Sent Events; read-only.

Endpoints, all ``GET`` (any other method is ``405``; nothing a request says reaches the bench):

- ``/``: the page; ``/assets/plotly.min.js`` from the installed ``plotly`` package (no CDN: the page
  works without internet); ``/assets/view.js`` and ``/assets/view.css`` from this package;
- ``/api/state``: everything the page shows, as JSON (``Feed.snapshot``);
- ``/api/sweep?index=N``: sweep ``N`` (replay; a file-backed view reads its Touchstone file);
- ``/api/events?after=SEQ``: the page events after ``SEQ`` as a Server-Sent Events stream
  (``event: reset`` when the backlog no longer reaches back: load the state again).

It binds 127.0.0.1 unless told otherwise, and then answers only requests whose ``Host`` is the
address it serves (a page elsewhere cannot read it through a rebinding name). A browser that goes
away ends its own stream thread; the procedure never waits on one.
"""

from __future__ import annotations

import errno
import json
import threading
from functools import lru_cache
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlparse

from tunekit.view.defaults import DEFAULT_HOST, DEFAULT_PORT
from tunekit.view.feed import Feed
from tunekit.view.sources import ViewError

#: an idle stream sends a comment this often, so a browser that went away is noticed
HEARTBEAT_S = 10.0
_STATIC = {"/assets/view.js": ("view.js", "text/javascript; charset=utf-8"),
           "/assets/view.css": ("view.css", "text/css; charset=utf-8"),
           "/": ("index.html", "text/html; charset=utf-8"), "/index.html": ("index.html", "text/html; charset=utf-8")}


class ViewPortError(ViewError):
    """The view cannot listen where it was asked (the port in use, an address not of this machine)."""


@lru_cache(maxsize=1)
def plotly_js() -> bytes:
    """The plotly.js bundle of the installed ``plotly`` package."""
    try:
        import plotly
    except ImportError:
        raise ViewError("tunekit view draws with plotly, which is not installed: pip install 'plotly>=6,<8'") from None
    path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ViewError(f"the plotly package has no readable {path} ({exc.strerror or exc}); reinstall plotly") from None


@lru_cache(maxsize=8)
def _static(name: str) -> bytes:
    return resources.files("tunekit.view").joinpath("static", name).read_bytes()


class ViewServer:
    """Serves ``feed`` on ``host:port`` (0: a free port) in daemon threads until ``stop()``.

    Raises:
        ViewPortError: at ``start()``, when the address cannot be bound (naming it).
    """

    def __init__(self, feed: Feed, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
        self.feed, self.host, self.requested_port = feed, host, int(port)
        self.port: int | None = None
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self.stopping = threading.Event()
        self.streams = 0  # open event streams (browsers watching)
        self.disconnects = 0  # streams that ended because the browser went away

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> "ViewServer":
        handler = type("Handler", (_Handler,), {"view": self})
        server_class = ThreadingHTTPServer
        if ":" in self.host:
            import socket

            server_class = type("Server6", (ThreadingHTTPServer,), {"address_family": socket.AF_INET6})
        try:
            httpd = server_class((self.host, self.requested_port), handler)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ViewPortError(
                    f"tunekit view cannot listen on {self.host}:{self.requested_port}: the port is in use (another "
                    "tunekit view, or another server). Pick another with --view-port/--port, or 0 for a free one; "
                    "nothing was tuned or changed") from None
            raise ViewPortError(f"tunekit view cannot listen on {self.host}:{self.requested_port} ({exc.strerror or exc}); "
                                "give an address of this machine (default 127.0.0.1) and a free port") from None
        httpd.daemon_threads = True
        self._httpd = httpd
        self.port = httpd.server_address[1]
        self._thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="tunekit-view-http", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.stopping.set()
        self.feed.wake_streams()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def allowed_host(self, header: str | None) -> bool:
        if self.host not in ("127.0.0.1", "::1", "localhost"):
            return True  # bound elsewhere on purpose (--host): any name the user reaches it by
        if not header:
            return False
        name = header.rsplit(":", 1)[0] if not header.startswith("[") else header[1:].split("]")[0]
        return name in ("127.0.0.1", "localhost", "::1")


class _Handler(BaseHTTPRequestHandler):
    view: ViewServer
    server_version = "tunekit-view"
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args):  # noqa: A002 - the page's requests are not the operator's business
        pass

    # read-only: every method that could change something is refused
    def _refuse(self):
        self.send_response(HTTPStatus.METHOD_NOT_ALLOWED)
        self.send_header("Allow", "GET, HEAD")
        self.send_header("Content-Length", "0")
        self.end_headers()

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _refuse

    def do_HEAD(self):
        self.do_GET(body=False)

    def do_GET(self, body: bool = True):
        if not self.view.allowed_host(self.headers.get("Host")):
            return self._send(HTTPStatus.MISDIRECTED_REQUEST, b"unknown host", "text/plain", body)
        url = urlparse(self.path)
        try:
            if url.path in _STATIC:
                name, kind = _STATIC[url.path]
                return self._send(HTTPStatus.OK, _static(name), kind, body, cache=url.path != "/")
            if url.path == "/assets/plotly.min.js":
                return self._send(HTTPStatus.OK, plotly_js(), "text/javascript; charset=utf-8", body, cache=True)
            if url.path == "/favicon.ico":
                return self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon", body, cache=True)
            if url.path == "/api/state":
                return self._json(self.view.feed.snapshot(), body)
            if url.path == "/api/sweep":
                query = parse_qs(url.query)
                try:
                    index = int(query.get("index", ["-1"])[0])
                except ValueError:
                    return self._send(HTTPStatus.BAD_REQUEST, b"index must be an integer", "text/plain", body)
                try:
                    sweep = self.view.feed.sweep(index)
                except ViewError as exc:
                    return self._json({"error": str(exc)}, body, HTTPStatus.UNPROCESSABLE_ENTITY)
                if sweep is None:
                    return self._send(HTTPStatus.NOT_FOUND, b"no such sweep", "text/plain", body)
                return self._json(sweep, body)
            if url.path == "/api/events" and body:
                query = parse_qs(url.query)
                try:
                    after = int(query.get("after", [self.headers.get("Last-Event-ID") or "0"])[0])
                except ValueError:
                    after = 0
                return self._stream(after)
        except (BrokenPipeError, ConnectionResetError):
            return None
        return self._send(HTTPStatus.NOT_FOUND, b"not found", "text/plain", body)

    def _send(self, status, data: bytes, kind: str, body: bool = True, cache: bool = False):
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if body:
            self.wfile.write(data)

    def _json(self, data, body: bool = True, status=HTTPStatus.OK):
        payload = json.dumps(data, allow_nan=False, separators=(",", ":")).encode()
        self._send(status, payload, "application/json", body)

    def _stream(self, after: int) -> None:
        view = self.view
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        view.streams += 1
        try:
            self.wfile.write(b"retry: 1000\n\n")
            self.wfile.flush()
            while not view.stopping.is_set():
                events = view.feed.events_after(after, HEARTBEAT_S)
                if events is None:
                    self.wfile.write(f"event: reset\ndata: {view.feed.seq}\n\n".encode())
                    self.wfile.flush()
                    return
                if not events:
                    self.wfile.write(b": idle\n\n")
                else:
                    chunk = []
                    for event in events:
                        chunk.append(f"id: {event['seq']}\ndata: {json.dumps(event, allow_nan=False)}\n\n")
                        after = event["seq"]
                    self.wfile.write("".join(chunk).encode())
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, ConnectionAbortedError, TimeoutError, OSError):
            view.disconnects += 1  # the browser went away: this stream ends, nothing else does
        finally:
            view.streams -= 1
