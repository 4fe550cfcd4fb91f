"""Unit handlers: what puts the next unit on the bench in a production run (``tunekit apply --units``).

Two kinds:

- ``OperatorHandler``: a person swaps the unit and confirms at a prompt (the default);
- ``HandlerClient``: a handler (a pick-and-place, the loopback bench's) over a line protocol on a
  socket (``socket://host:port``), one request line, one answer line, UTF-8::

      MOUNT <serial>      ->  OK <serial> [detail]        (the unit is mounted, screws engaged)
                          ->  ERR <reason>
      UNIT?               ->  <serial> | NONE             (what stands on the bench now)

``tunekit bench serve`` serves it on the loopback (its unit seed and screw start follow from the
serial), so a production run there tunes a different unit each time, as on a line.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from urllib.parse import urlparse

from tunekit.hardware.errors import BenchConfigError, HardwareError


class HandlerError(HardwareError):
    """The unit handler failed or refused (it names the handler, the request and its answer)."""


class OperatorHandler:
    """An operator mounts each unit and confirms at a prompt (``ask(text) -> answer``)."""

    describe = "the operator"

    def __init__(self, ask: Callable[[str], str]):
        self.ask = ask
        self.serial: str | None = None

    def current(self) -> str | None:
        return self.serial

    def mount(self, serial: str) -> str:
        self.ask(f"put unit {serial} on the bench, screws engaged, then press Enter")
        self.serial = serial
        return ""


class HandlerClient:
    """The handler protocol (module docstring) over ``socket://host:port``.

    Args:
        url: ``socket://host:port``.
        timeout_s: longest wait for an answer (a mount may take a while on a real handler).
    """

    def __init__(self, url: str, timeout_s: float = 60.0):
        parsed = urlparse(url)
        if parsed.scheme != "socket" or not parsed.hostname or parsed.port is None:
            raise BenchConfigError(f"--handler {url!r} is not socket://host:port (tunekit bench serve prints its handler's)")
        self.url, self.address, self.timeout_s = url, (parsed.hostname, parsed.port), float(timeout_s)
        self.describe = f"handler {url}"

    def _request(self, line: str) -> str:
        try:
            with socket.create_connection(self.address, timeout=self.timeout_s) as conn:
                conn.sendall(line.encode() + b"\n")
                answer = b""
                while not answer.endswith(b"\n"):
                    chunk = conn.recv(4096)
                    if not chunk:
                        break
                    answer += chunk
        except OSError as exc:
            raise HandlerError(f"unit handler {self.url}: {line!r} got no answer ({exc.strerror or exc}); is the handler "
                               "(tunekit bench serve) running?") from None
        text = answer.decode("utf-8", "replace").strip()
        if not text:
            raise HandlerError(f"unit handler {self.url}: {line!r} got no answer (the connection closed)")
        if text.startswith("ERR"):
            raise HandlerError(f"unit handler {self.url} refused {line!r}: {text[3:].strip()}")
        return text

    def current(self) -> str | None:
        text = self._request("UNIT?")
        return None if text == "NONE" else text

    def mount(self, serial: str) -> str:
        text = self._request(f"MOUNT {serial}")
        if not text.startswith(f"OK {serial}"):
            raise HandlerError(f"unit handler {self.url}: MOUNT {serial} answered {text!r}, not 'OK {serial} ...'")
        return text[len(f"OK {serial}"):].strip()
