"""A small threaded TCP server for the loopback instruments: loopback addresses only, bounded life.

Each accepted connection gets a handler thread. Every blocking call has a short timeout so the
threads notice ``stop()`` (or the end of ``lifetime_s``) within a fraction of a second; nothing
here can keep a test process alive.
"""

from __future__ import annotations

import ipaddress
from abc import ABC, abstractmethod
import socket
import threading
import time

from tunekit.hardware.errors import BenchConfigError

POLL_S = 0.05


def check_loopback(host: str) -> str:
    """``host`` if it is a loopback address (127.0.0.0/8, ::1, localhost), else an error."""
    if host == "localhost":
        return "127.0.0.1"
    try:
        if ipaddress.ip_address(host).is_loopback:
            return host
    except ValueError:
        pass
    raise BenchConfigError(
        f"the loopback bench serves only loopback addresses (127.0.0.1, ::1, localhost), got {host!r}; "
        "it is a simulator for tests and demos, not a network service"
    )


class TcpServer(ABC):
    """Listen on ``host:port`` (0: an ephemeral port) and run ``handle(conn)`` per connection.

    Args:
        host: loopback address to bind.
        port: TCP port; 0 picks a free one (see ``.port`` after ``start()``).
        lifetime_s: stop by itself after this many seconds (None: until ``stop()``).
        max_connections: connections served at once; more are closed at accept.
    """

    name = "server"

    def __init__(self, host: str = "127.0.0.1", port: int = 0, lifetime_s: float | None = None, max_connections: int = 8):
        self.host = check_loopback(host)
        self.requested_port = int(port)
        self.lifetime_s = lifetime_s
        self.max_connections = max_connections
        self.port: int | None = None
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._connections: set[socket.socket] = set()
        self._lock = threading.RLock()
        self._deadline: float | None = None

    # -- life -----------------------------------------------------------------------------------
    def start(self) -> "TcpServer":
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        listener = socket.socket(family, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((self.host, self.requested_port))
        except OSError as exc:
            listener.close()
            raise BenchConfigError(f"loopback {self.name}: cannot listen on {self.host}:{self.requested_port} ({exc}); "
                                   "pick another port or 0 for a free one") from None
        listener.listen(4)
        listener.settimeout(POLL_S)
        self._listener = listener
        self.port = listener.getsockname()[1]
        self._deadline = None if self.lifetime_s is None else time.monotonic() + self.lifetime_s
        thread = threading.Thread(target=self._accept_loop, name=f"tunekit-{self.name}-accept", daemon=True)
        thread.start()
        self._threads.append(thread)
        return self

    @property
    def running(self) -> bool:
        return not self.stopping

    @property
    def stopping(self) -> bool:
        if self._deadline is not None and time.monotonic() > self._deadline:
            self._stop.set()
        return self._stop.is_set()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self.drop_connections()
        if self._listener is not None:
            self._listener.close()
        end = time.monotonic() + timeout_s
        for thread in list(self._threads):
            if thread is not threading.current_thread():
                thread.join(max(0.0, end - time.monotonic()))

    def wait(self) -> None:
        """Block until the server stops (``stop()``, its lifetime, or Ctrl-C in the caller)."""
        while not self.stopping:
            time.sleep(0.1)

    def drop_connections(self) -> None:
        """Close every open connection (a cable pulled); the server keeps listening."""
        with self._lock:
            for conn in list(self._connections):
                _close(conn)
            self._connections.clear()

    def __enter__(self):
        if self._listener is None:
            self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    # -- connections ----------------------------------------------------------------------------
    def _accept_loop(self) -> None:
        while not self.stopping:
            try:
                conn, _ = self._listener.accept()
            except (socket.timeout, TimeoutError):
                continue
            except OSError:
                break
            with self._lock:
                if len(self._connections) >= self.max_connections:
                    _close(conn)
                    continue
                self._connections.add(conn)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(POLL_S)
            thread = threading.Thread(target=self._serve, args=(conn,), name=f"tunekit-{self.name}-conn", daemon=True)
            thread.start()
            self._threads = [t for t in self._threads if t.is_alive()] + [thread]

    def _serve(self, conn: socket.socket) -> None:
        try:
            self.handle(conn)
        except OSError:
            pass
        finally:
            with self._lock:
                self._connections.discard(conn)
            _close(conn)

    @abstractmethod
    def handle(self, conn: socket.socket) -> None:
        """Serve one client connection until it closes (the protocol of the subclass)."""

    def recv(self, conn: socket.socket) -> bytes | None:
        """Bytes received, ``b""`` when none arrived within the poll period, None when closed."""
        try:
            data = conn.recv(65536)
        except (socket.timeout, TimeoutError):
            return b""
        except OSError:
            return None
        return data if data else None


def _close(conn: socket.socket) -> None:
    try:
        conn.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    conn.close()
