"""The loopback's unit handler: the hand (or the pick-and-place) that swaps the unit on the bench.

A line protocol on 127.0.0.1, the one ``tunekit.hardware.handler.HandlerClient`` speaks (see
there): ``MOUNT <serial>`` puts unit ``<serial>`` on the loopback bench (``LoopbackBench.mount``:
its unit seed and its screws' positions follow from the serial) and answers ``OK <serial>
unit_seed=<n>``; ``UNIT?`` answers the serial on the bench, ``NONE`` before the first mount.
Anything else, or a mount that cannot be made, answers ``ERR <reason>``.
"""

from __future__ import annotations

import socket
from collections.abc import Callable

from tunekit.hardware.loopback.tcp import TcpServer


class HandlerServer(TcpServer):
    """Serves ``mount(serial) -> unit seed`` and ``current() -> serial or None`` over the handler protocol."""

    name = "handler"

    def __init__(self, mount: Callable[[str], int], current: Callable[[], str | None], host: str = "127.0.0.1",
                 port: int = 0, lifetime_s: float | None = None):
        super().__init__(host, port, lifetime_s)
        self.mount, self.current = mount, current
        self.lines: list[str] = []

    def handle(self, conn: socket.socket) -> None:
        buffer = b""
        while not self.stopping:
            data = self.recv(conn)
            if data is None:
                return
            buffer += data
            while b"\n" in buffer:
                raw, buffer = buffer.split(b"\n", 1)
                text = raw.decode("utf-8", "replace").strip()
                if text:
                    self.lines.append(text)
                    conn.sendall(self.execute(text).encode() + b"\n")

    def execute(self, text: str) -> str:
        command, _, argument = text.partition(" ")
        if command.upper() == "UNIT?":
            return self.current() or "NONE"
        if command.upper() == "MOUNT":
            serial = argument.strip()
            if not serial or any(ch.isspace() for ch in serial):
                return "ERR MOUNT takes one serial number without spaces"
            try:
                seed = self.mount(serial)
            except (RuntimeError, ValueError) as exc:
                return f"ERR {exc}"
            return f"OK {serial} unit_seed={seed}"
        return f"ERR unknown command {command!r}; the handler knows MOUNT <serial> and UNIT?"
