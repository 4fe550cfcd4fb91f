"""A SCPI network analyzer on a loopback raw socket (port 5025 style), for tests and demos.

It speaks the subset of the Rohde & Schwarz ZNB/ZND, Keysight ENA (E5071C/E5080) and Keysight PNA
command sets that ``scpi-vna`` uses, in any of their short/long forms: sweep set-up
(``SENS1:FREQ:STAR/STOP``, ``SENS1:SWE:POIN``), traces (``CALC1:PAR:SDEF``, ``CALC1:PAR:DEF:EXT``,
``CALC1:PAR<n>:DEF``), single sweeps (``INIT1:CONT OFF`` + ``INIT1:IMM``, ``TRIG:SOUR BUS`` +
``TRIG:SING``, ``SENS1:SWE:MODE SING``), data transfer (``FORM REAL,32|REAL,64|ASC``,
``FORM:BORD NORM|SWAP``, ``CALC1:DATA? SDAT``, ``CALC1:DATA:SDAT?``), stimulus queries and the error
queue (``SYST:ERR?``), the sweep type (``SENS1:SWE:TYPE LIN|LOG``) and the correction state
(``SENS1:CORR:STAT?``). Unknown headers land in the error queue as ``-113,"Undefined header"``, as
on an instrument.

The traces come from a ``LoopbackUnit`` (a simulated filter whose screws the fake robot moves).
``faults`` injects the failures a bench sees: see ``VnaFaults``.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from tunekit.hardware import scpi
from tunekit.hardware.loopback.faults import FaultSwitches
from tunekit.hardware.loopback.tcp import TcpServer
from tunekit.hardware.loopback.unit import LoopbackUnit

PERSONAS = {
    "rohde-schwarz": "Rohde-Schwarz,ZNB8-2Port,1311601062100000,3.45 (tunekit loopback)",
    "keysight-ena": "Keysight Technologies,E5071C,MY46100000,B.14.10 (tunekit loopback)",
    "keysight-pna": "Keysight Technologies,N5222B,MY56100000,A.13.95.09 (tunekit loopback)",
}

MNEMONICS = [
    "SENSe", "FREQuency", "STARt", "STOP", "CENTer", "SPAN", "SWEep", "POINts", "CALCulate", "PARameter",
    "SDEFine", "DEFine", "EXTended", "SELect", "CATalog", "DELete", "ALL", "COUNt", "DATA", "SDATa", "FDATa",
    "STIMulus", "FORMat", "BORDer", "INITiate", "CONTinuous", "IMMediate", "SYSTem", "ERRor", "NEXT",
    "TRIGger", "SEQuence", "SOURce", "SINGle", "MODE", "DISPlay", "WINDow", "TRACe", "FEED", "BANDwidth",
    "BWIDth", "RESolution", "X", "VALues", "MEASure", "STATe", "TIME", "TYPE", "CORRection",
]
_SHORT = {}
for _long in MNEMONICS:
    _s, _l = scpi.mnemonic(_long)
    _SHORT[_s] = _s
    _SHORT[_l] = _s
# nodes that may be left out of a header: TRIG[:SEQ]:SING, INIT[:IMM], FORM[:DATA], SYST:ERR[:NEXT]?
_OPTIONAL = {("TRIG", "SEQ"), ("INIT", "IMM"), ("FORM", "DATA"), ("ERR", "NEXT"), ("X", "VAL")}


@dataclass
class VnaFaults(FaultSwitches):
    """Fault-injection switches. Each counter fires that many times (then stays off).

    Attributes:
        drop_mid_block: send half of the next data block, then close the connection.
        truncate_block: send half of the next data block, then nothing more (the client times out).
        garble_block: send the next data block with a corrupted header.
        stall_opc: never answer the next ``*OPC?`` (a sweep that does not complete).
        sweep_error: push ``sweep_error_code/text`` into the error queue at the next sweep.
        latency_s: extra delay before every reply, seconds.
    """

    INSTRUMENT = "VNA"
    SWITCHES = ("drop_mid_block", "truncate_block", "garble_block", "stall_opc", "sweep_error")
    drop_mid_block: int = 0
    truncate_block: int = 0
    garble_block: int = 0
    stall_opc: int = 0
    sweep_error: int = 0
    sweep_error_code: int = -240
    sweep_error_text: str = "Hardware error; receiver overload at port 2"
    latency_s: float = 0.0

    def clear(self) -> None:
        super().clear()
        self.latency_s = 0.0


class _Drop(Exception):
    """Close this connection now (fault injection)."""


class _Stall(Exception):
    """Answer nothing more on this connection until the client goes away."""


class ScpiVnaServer(TcpServer):
    """The loopback VNA.

    Args:
        unit: the simulated filter the VNA is connected to.
        persona: which instrument ``*IDN?`` claims to be (rohde-schwarz, keysight-ena, keysight-pna);
            every dialect is understood whatever the persona.
        host: loopback address.
        port: TCP port (0: ephemeral).
        sweep_time_s: time one sweep takes (the ``*OPC?`` reply waits for it).
        lifetime_s: stop by itself after this long (None: until ``stop()``).
    """

    name = "vna"

    def __init__(self, unit: LoopbackUnit, persona: str = "rohde-schwarz", host: str = "127.0.0.1", port: int = 0,
                 sweep_time_s: float = 0.0, lifetime_s: float | None = None):
        super().__init__(host, port, lifetime_s)
        if persona not in PERSONAS:
            raise ValueError(f"unknown VNA persona {persona!r}; choose one of {', '.join(PERSONAS)}")
        self.unit = unit
        self.persona = persona
        self.sweep_time_s = float(sweep_time_s)
        self.faults = VnaFaults()
        # instrument states a bench meets: a VNA left in a log sweep, one whose sweep type cannot be
        # changed remotely, one that rounds the IF bandwidth to its own steps, calibration off
        self.power_on_sweep_type = "LIN"
        self.sweep_type_locked = False
        self.round_if_bandwidth = False
        self.power_on_correction = True
        self.commands: deque[str] = deque(maxlen=200)  # recent commands, for tests and debugging
        self.stats = {"sweeps": 0, "blocks": 0, "commands": 0}
        self._state_lock = threading.RLock()
        self.reset()

    # -- instrument state -----------------------------------------------------------------------
    def reset(self) -> None:
        f = self.unit.frequencies_mhz
        with self._state_lock:
            self.start_hz = float(f[0]) * 1e6
            self.stop_hz = float(f[-1]) * 1e6
            self.points = int(f.shape[0])
            self.if_bandwidth_hz = 1000.0
            self.sweep_type = getattr(self, "power_on_sweep_type", "LIN")
            self.correction = getattr(self, "power_on_correction", True)
            self.data_format: str | int = "ASC"  # "ASC", 32 or 64
            self.byte_order = "NORM"
            self.continuous = True
            self.trigger_source = "INT"
            self.traces: dict[str, str] = {"Trc1": "S21"} if self.persona == "rohde-schwarz" else {"1": "S11"}
            self.selected = next(iter(self.traces))
            self.errors: deque[tuple[int, str]] = deque()
            self.data: dict[str, np.ndarray] | None = None

    def frequencies_hz(self) -> np.ndarray:
        if self.sweep_type == "LOG":
            return np.geomspace(self.start_hz, self.stop_hz, self.points)
        return np.linspace(self.start_hz, self.stop_hz, self.points)

    def push_error(self, code: int, text: str) -> None:
        with self._state_lock:
            if len(self.errors) >= 10:
                self.errors[-1] = (-350, "Queue overflow")
            else:
                self.errors.append((code, text))

    def _sweep(self) -> None:
        if self.sweep_time_s > 0:
            time.sleep(self.sweep_time_s)
        data = self.unit.sweep(self.frequencies_hz() / 1e6)
        with self._state_lock:
            self.data = data
            self.stats["sweeps"] += 1
        if self.faults.take("sweep_error"):
            self.push_error(self.faults.sweep_error_code, self.faults.sweep_error_text)

    def _trace_data(self) -> dict[str, np.ndarray]:
        free_running = self.continuous and self.trigger_source in ("INT", "IMM")
        if free_running or self.data is None or len(self.data["S11"]) != self.points:
            self._sweep()
        return self.data

    # -- connection -----------------------------------------------------------------------------
    def handle(self, conn: socket.socket) -> None:
        buffer = bytearray()
        while not self.stopping:
            data = self.recv(conn)
            if data is None:
                return
            buffer.extend(data)
            while b"\n" in buffer:
                line, _, rest = bytes(buffer).partition(b"\n")
                buffer = bytearray(rest)
                try:
                    reply = self.execute(line.decode("ascii", "replace").strip())
                except _Drop:
                    return
                except _Stall:
                    self._stall(conn)
                    return
                except _PartialBlock as partial:
                    conn.sendall(partial.data)
                    if not partial.drop:
                        self._stall(conn)
                    return
                if reply is not None:
                    if self.faults.latency_s:
                        time.sleep(self.faults.latency_s)
                    conn.sendall(reply)

    def _stall(self, conn: socket.socket) -> None:
        while not self.stopping:
            if self.recv(conn) is None:
                return

    def execute(self, line: str) -> bytes | None:
        """Run one program message (commands separated by ';'); the reply bytes, or None."""
        if not line:
            return None
        replies: list[bytes] = []
        path: list[str] = []
        for command in _split_commands(line):
            header, _, args = command.strip().partition(" ")
            if not header:
                continue
            self.commands.append(command.strip())
            self.stats["commands"] += 1
            if not header.startswith((":", "*")) and path:
                header = ":".join(path) + ":" + header  # SCPI: relative to the previous header's branch
            if not header.startswith("*"):
                path = header.lstrip(":").split(":")[:-1]
            reply = self._dispatch(header, _split_args(args))
            if reply is not None:
                replies.append(reply)
        if not replies:
            return None
        return b";".join(replies) + b"\n"

    # -- commands -------------------------------------------------------------------------------
    def _dispatch(self, header: str, args: list[str]) -> bytes | None:
        query = header.endswith("?")
        if header.startswith("*"):
            return self._common(header.upper(), args)
        try:
            nodes = scpi.split_header(header.rstrip("?"))
        except ValueError:
            self.push_error(-102, "Syntax error")
            return None
        short = [(_SHORT.get(token, token), suffix) for token, suffix in nodes]
        kept = [short[0]] if short else []
        for prev, node in zip(short, short[1:]):
            if (prev[0], node[0]) not in _OPTIONAL:
                kept.append(node)
        if kept and kept[0][0] == "INIT" and len(short) == 2 and short[1][0] == "IMM":
            kept = [kept[0]]
        key = ":".join(token for token, _ in kept) + ("?" if query else "")
        suffixes = [suffix for _, suffix in kept]
        handler = _HANDLERS.get(key)
        if handler is None:
            self.push_error(-113, "Undefined header")
            return None
        try:
            with self._state_lock:
                return handler(self, args, suffixes)
        except (_Drop, _Stall):
            raise
        except (ValueError, IndexError, KeyError):
            self.push_error(-224, "Illegal parameter value")
            return None

    def _common(self, header: str, args: list[str]) -> bytes | None:
        if header == "*IDN?":
            return PERSONAS[self.persona].encode()
        if header == "*RST":
            self.reset()
            return None
        if header == "*CLS":
            with self._state_lock:
                self.errors.clear()
            return None
        if header == "*OPC?":
            if self.faults.take("stall_opc"):
                raise _Stall()
            return b"1"
        if header in ("*WAI", "*OPC"):
            return None
        if header == "*ESR?":
            return b"0"
        if header == "*TST?":
            return b"0"
        self.push_error(-113, "Undefined header")
        return None

    def _block(self, values: np.ndarray) -> bytes:
        if self.data_format == "ASC":
            return ",".join(f"{v:.10e}" for v in values).encode()
        payload = scpi.encode_values(values, int(self.data_format), self.byte_order)
        block = scpi.encode_block(payload)
        self.stats["blocks"] += 1
        if self.faults.take("garble_block"):
            return b"#9" + b"x7" * 4 + block[10:]
        if self.faults.take("drop_mid_block") or self.faults.take("truncate_block"):
            raise _PartialBlock(block[: len(block) // 2], drop="drop_mid_block" == self.faults.fired[-1])
        return block


class _PartialBlock(Exception):
    def __init__(self, data: bytes, drop: bool):
        self.data, self.drop = data, drop


# Handlers: (server, args, suffixes) -> reply bytes or None. Suffix None means the default 1.


def _num(text: str) -> float:
    text = text.strip().upper()
    for unit, scale in (("GHZ", 1e9), ("MHZ", 1e6), ("KHZ", 1e3), ("HZ", 1.0)):
        if text.endswith(unit):
            return float(text[: -len(unit)]) * scale
    return float(text)


def _fmt(value: float) -> bytes:
    return f"{value:.12g}".encode()


def _bool(text: str) -> bool:
    word = text.strip().upper()
    if word in ("ON", "1"):
        return True
    if word in ("OFF", "0"):
        return False
    raise ValueError(word)


def _set(attr: str, convert):
    def handler(server: ScpiVnaServer, args, suffixes):
        setattr(server, attr, convert(args[0]))
        server.data = None

    return handler


def _get(attr: str, render):
    def handler(server: ScpiVnaServer, args, suffixes):
        return render(getattr(server, attr))

    return handler


def _points(text: str) -> int:
    n = int(float(text))
    if not 2 <= n <= 100_001:
        raise ValueError(n)
    return n


def _format(server: ScpiVnaServer, args, suffixes):
    word = ",".join(a.strip().upper() for a in args)
    if word.startswith("ASC"):
        server.data_format = "ASC"
    elif word in ("REAL,32", "REAL32"):
        server.data_format = 32
    elif word in ("REAL,64", "REAL64") or (word == "REAL" and server.persona == "keysight-ena"):
        server.data_format = 64
    elif word == "REAL":
        server.data_format = 32
    else:
        raise ValueError(word)


def _format_query(server: ScpiVnaServer, args, suffixes):
    if server.data_format == "ASC":
        return b"ASC,0"
    return f"REAL,{server.data_format}".encode()


def _border(server: ScpiVnaServer, args, suffixes):
    word = args[0].strip().upper()
    if word.startswith("NORM"):
        server.byte_order = "NORM"
    elif word.startswith("SWAP"):
        server.byte_order = "SWAP"
    else:
        raise ValueError(word)


def _sparam(text: str) -> str:
    word = text.strip().strip("'\"").upper()
    if word not in ("S11", "S21", "S12", "S22"):
        raise ValueError(word)
    return word


def _define_named(server: ScpiVnaServer, args, suffixes):  # CALC:PAR:SDEF 'name','S11' / DEF:EXT
    name, param = args[0].strip("'\""), _sparam(args[1])
    if name in server.traces:
        server.push_error(-114, "Trace name already exists")  # what a ZNB says; keep the old one
        return None
    server.traces[name] = param
    server.selected = name


def _define_numbered(server: ScpiVnaServer, args, suffixes):  # ENA: CALC1:PAR<n>:DEF S11
    number = suffixes[1] or 1
    server.traces[str(number)] = _sparam(args[0])


def _define_query(server: ScpiVnaServer, args, suffixes):
    if args and args[0]:
        return f"'{server.traces[args[0].strip(chr(39) + chr(34))]}'".encode()
    return server.traces[str(suffixes[1] or 1)].encode()


def _catalog(server: ScpiVnaServer, args, suffixes):
    items = ",".join(f"{name},{param}" for name, param in server.traces.items())
    return f"'{items}'".encode()


def _delete(server: ScpiVnaServer, args, suffixes):
    server.traces.pop(args[0].strip("'\""))


def _delete_all(server: ScpiVnaServer, args, suffixes):
    server.traces.clear()


def _select(server: ScpiVnaServer, args, suffixes):
    if args and args[0]:
        name = args[0].strip("'\"")
    else:
        name = str(suffixes[1] or 1)
    if name not in server.traces:
        raise KeyError(name)
    server.selected = name


def _count(server: ScpiVnaServer, args, suffixes):  # ENA: CALC1:PAR:COUN n
    n = int(float(args[0]))
    if not 1 <= n <= 16:
        raise ValueError(n)
    for i in range(1, n + 1):
        server.traces.setdefault(str(i), "S11")
    for key in [k for k in server.traces if k.isdigit() and int(k) > n]:
        server.traces.pop(key)


def _count_query(server: ScpiVnaServer, args, suffixes):
    return str(len(server.traces)).encode()


def _data_query(server: ScpiVnaServer, args, suffixes):  # CALC:DATA? SDAT|FDAT (R&S, PNA)
    kind = args[0].strip().upper() if args and args[0] else "SDAT"
    if kind.startswith("SDAT"):
        return _sdata(server)
    if kind.startswith("FDAT"):
        z = server._trace_data()[server.traces[server.selected]]
        return server._block(20 * np.log10(np.maximum(np.abs(z), 1e-15)))
    raise ValueError(kind)


def _sdata(server: ScpiVnaServer, args=None, suffixes=None):
    if server.selected not in server.traces:
        raise KeyError(server.selected)
    z = server._trace_data()[server.traces[server.selected]]
    return server._block(scpi.interleave(z))


def _stimulus(server: ScpiVnaServer, args, suffixes):
    return server._block(server.frequencies_hz())


def _init(server: ScpiVnaServer, args, suffixes):
    server._sweep()


def _trigger_single(server: ScpiVnaServer, args, suffixes):
    if server.trigger_source != "BUS" or not server.continuous:
        # an ENA ignores a bus trigger unless it is waiting for one
        server.push_error(-211, "Trigger ignored")
        return None
    server._sweep()


def _trigger_source(server: ScpiVnaServer, args, suffixes):
    word = args[0].strip().upper()
    for full in ("INTERNAL", "EXTERNAL", "MANUAL", "BUS", "IMMEDIATE"):
        if full.startswith(word[:3]):
            server.trigger_source = full[:3] if full != "BUS" else "BUS"
            return None
    raise ValueError(word)


def _sweep_mode(server: ScpiVnaServer, args, suffixes):  # PNA: SENS1:SWE:MODE SING|HOLD|CONT
    word = args[0].strip().upper()
    if word.startswith("SING"):
        server.continuous = False
        server._sweep()
    elif word.startswith("HOLD"):
        server.continuous = False
    elif word.startswith("CONT"):
        server.continuous = True
    else:
        raise ValueError(word)


def _sweep_type(server: ScpiVnaServer, args, suffixes):
    word = args[0].strip().upper()
    if word.startswith("LIN"):
        wanted = "LIN"
    elif word.startswith("LOG"):
        wanted = "LOG"
    else:
        raise ValueError(word)
    if not server.sweep_type_locked:  # a locked instrument accepts the command and keeps its sweep
        server.sweep_type = wanted
        server.data = None


_IF_STEPS = (1.0, 1.5, 2.0, 3.0, 5.0, 7.0)


def _if_bandwidth(server: ScpiVnaServer, args, suffixes):
    value = _num(args[0])
    if not value > 0:
        raise ValueError(value)
    if server.round_if_bandwidth:  # as a ZNB does: the next allowed step up
        decade = 10.0 ** np.floor(np.log10(value))
        value = next((step * decade for step in (*_IF_STEPS, 10.0) if step * decade >= value * (1 - 1e-9)), value)
    server.if_bandwidth_hz = value


def _error_query(server: ScpiVnaServer, args, suffixes):
    if server.errors:
        code, text = server.errors.popleft()
    else:
        code, text = 0, "No error"
    return f'{code:+d},"{text}"'.encode()


def _error_all(server: ScpiVnaServer, args, suffixes):
    items = [f'{c:+d},"{t}"' for c, t in server.errors] or ['0,"No error"']
    server.errors.clear()
    return ",".join(items).encode()


def _ignore(server, args, suffixes):
    return None


_HANDLERS = {
    "SENS:FREQ:STAR": _set("start_hz", _num),
    "SENS:FREQ:STAR?": _get("start_hz", _fmt),
    "SENS:FREQ:STOP": _set("stop_hz", _num),
    "SENS:FREQ:STOP?": _get("stop_hz", _fmt),
    "SENS:SWE:POIN": _set("points", _points),
    "SENS:SWE:POIN?": _get("points", lambda v: str(v).encode()),
    "SENS:BAND": _if_bandwidth,
    "SENS:BAND:RES": _if_bandwidth,
    "SENS:BWID": _if_bandwidth,
    "SENS:BWID:RES": _if_bandwidth,
    "SENS:SWE:TYPE": _sweep_type,
    "SENS:SWE:TYPE?": _get("sweep_type", lambda v: v.encode()),
    "SENS:CORR:STAT": _set("correction", _bool),
    "SENS:CORR:STAT?": _get("correction", lambda v: b"1" if v else b"0"),
    "SENS:BAND?": _get("if_bandwidth_hz", _fmt),
    "SENS:BAND:RES?": _get("if_bandwidth_hz", _fmt),
    "SENS:BWID?": _get("if_bandwidth_hz", _fmt),
    "SENS:SWE:MODE": _sweep_mode,
    "SENS:FREQ:DATA?": _stimulus,
    "SENS:X?": _stimulus,
    "CALC:X?": _stimulus,
    "CALC:DATA:STIM?": _stimulus,
    "INIT:CONT": _set("continuous", _bool),
    "INIT:CONT?": _get("continuous", lambda v: b"1" if v else b"0"),
    "INIT": _init,
    "TRIG:SOUR": _trigger_source,
    "TRIG:SOUR?": _get("trigger_source", lambda v: v.encode()),
    "TRIG:SING": _trigger_single,
    "FORM": _format,
    "FORM?": _format_query,
    "FORM:BORD": _border,
    "FORM:BORD?": _get("byte_order", lambda v: v.encode()),
    "CALC:PAR:SDEF": _define_named,
    "CALC:PAR:DEF:EXT": _define_named,
    "CALC:PAR:DEF": _define_numbered,
    "CALC:PAR:DEF?": _define_query,
    "CALC:PAR:CAT?": _catalog,
    "CALC:PAR:DEL": _delete,
    "CALC:PAR:DEL:ALL": _delete_all,
    "CALC:PAR:SEL": _select,
    "CALC:PAR:COUN": _count,
    "CALC:PAR:COUN?": _count_query,
    "CALC:DATA?": _data_query,
    "CALC:DATA:SDAT?": _sdata,
    "SYST:ERR?": _error_query,
    "SYST:ERR:ALL?": _error_all,
    "DISP:WIND:TRAC:FEED": _ignore,
    "SYST:DISP:UPD": _ignore,
}


def _split_unquoted(text: str, separator: str) -> list[str]:
    """``text`` split at each ``separator`` that is not inside single or double quotes."""
    out, current, quote = [], [], None
    for ch in text:
        if quote:
            current.append(ch)
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
            current.append(ch)
        elif ch == separator:
            out.append("".join(current))
            current = []
        else:
            current.append(ch)
    out.append("".join(current))
    return out


def _split_commands(line: str) -> list[str]:
    return [c for c in _split_unquoted(line, ";") if c.strip()]


def _split_args(text: str) -> list[str]:
    text = text.strip()
    return [arg.strip() for arg in _split_unquoted(text, ",")] if text else []
