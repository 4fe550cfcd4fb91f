"""``scpi-vna``: a network analyzer over SCPI through PyVISA (pyvisa-py for raw sockets).

One measurement is one synchronised single sweep and two binary trace reads::

    INIT1:IMM;*OPC?                                  (R&S ZNB/ZND, Keysight PNA)
    :TRIG:SING;*OPC?                                 (Keysight ENA: TRIG:SOUR BUS, INIT:CONT ON)
    CALC1:PAR:SEL 'TK_S11';:CALC1:DATA? SDAT         -> #<n><len><re im re im ...>
    CALC1:PAR:SEL 'TK_S21';:CALC1:DATA? SDAT
    SYST:ERR?                                        -> 0,"No error"

Data come as REAL,32 (or 64) definite-length blocks with ``FORM:BORD SWAP`` set explicitly, so the
bytes are little-endian whatever the instrument's default.

The sweep is judged on the frequencies the analyzer was told to sweep: set-up asks for a linear
sweep, reads the stimulus back as REAL,64 (a REAL,32 stimulus turns 1805 MHz into 1804.999936 MHz,
off the passband edge) and compares it, the sweep type and the IF bandwidth with what was asked;
a difference stops with ``VnaStateError`` naming both. The sweep grid is then the commanded one,
in float64. The error-correction (calibration) state is read and reported, and refused when off
if ``require_correction``. ``check_state()`` repeats these checks (``tunekit apply`` does so before
its verification sweep). Latency: Nagle is switched off on the
socket (pyvisa-py leaves it on and its ``VI_ATTR_TCPIP_NODELAY`` setter is not wired for raw sockets,
so the option is set on the socket itself), there is no device clear per read, and set-up happens
once per connection. Faults: a timeout, a dropped connection or a garbled/truncated block closes
the connection, reconnects, sets up again and repeats the sweep (the screws have not moved), at most
``retries`` times; errors in the instrument's queue are raised at once, naming code and text.
"""

from __future__ import annotations

import errno
import socket
import time
from dataclasses import dataclass

import numpy as np

from tunekit.hardware import scpi
from tunekit.hardware.base import Vna, VnaSweep
from tunekit.hardware.errors import (
    BenchConfigError,
    VnaBlockError,
    VnaConnectionError,
    VnaError,
    VnaInstrumentError,
    VnaStateError,
    VnaTimeoutError,
)
from tunekit.hardware.params import ScpiVnaParams, defaults

TRACE_PREFIX = "TK_"


@dataclass(frozen=True)
class Dialect:
    """The commands one family of instruments needs (``ch``: channel, ``bits``: 32 or 64)."""

    name: str
    instruments: str

    def setup(self, vna: "ScpiVna") -> list[str]:
        ch = vna.channel
        commands = ["*CLS"]
        commands += self._single_sweep_mode(ch)
        if vna.start_mhz is not None:
            commands.append(f":SENS{ch}:FREQ:STAR {vna.start_mhz * 1e6:.0f}")
        if vna.stop_mhz is not None:
            commands.append(f":SENS{ch}:FREQ:STOP {vna.stop_mhz * 1e6:.0f}")
        if vna.points is not None:
            commands.append(f":SENS{ch}:SWE:POIN {vna.points}")
        commands.append(f":SENS{ch}:SWE:TYPE LIN")
        if vna.if_bandwidth_hz is not None:
            commands.append(f":SENS{ch}:BAND {vna.if_bandwidth_hz:g}")
        commands += self.data_format(64)  # the stimulus is read in float64; traces then in vna.bits
        commands.append(":FORM:BORD SWAP")
        return commands

    def state_queries(self, ch: int) -> dict[str, str]:
        """Queries of the settings a sweep depends on: sweep type, IF bandwidth, correction state."""
        return {"sweep_type": f":SENS{ch}:SWE:TYPE?", "if_bandwidth_hz": f":SENS{ch}:BAND?",
                "correction": f":SENS{ch}:CORR:STAT?"}

    def _single_sweep_mode(self, ch: int) -> list[str]:
        return [f":INIT{ch}:CONT OFF"]

    def data_format(self, bits: int) -> list[str]:
        return [f":FORM:DATA REAL,{bits}"]

    def define_traces(self, vna: "ScpiVna", catalog: str) -> list[str]:
        """Commands that create the S11/S21 traces missing from ``CALC:PAR:CAT?``'s reply."""
        existing = set(_catalog_names(catalog))
        return [self._define(vna.channel, i, p) for i, p in enumerate(vna.parameters, start=1)
                if TRACE_PREFIX + p not in existing]

    def _define(self, ch: int, index: int, parameter: str) -> str:
        return f":CALC{ch}:PAR:SDEF '{TRACE_PREFIX}{parameter}','{parameter}'"

    def catalog_query(self, ch: int) -> str | None:
        return f":CALC{ch}:PAR:CAT?"

    def trigger(self, ch: int) -> str:
        return f":INIT{ch}:IMM;*OPC?"

    def read_trace(self, ch: int, index: int, parameter: str) -> str:
        return f":CALC{ch}:PAR:SEL '{TRACE_PREFIX}{parameter}';:CALC{ch}:DATA? SDAT"

    def stimulus(self, ch: int) -> str:
        return f":CALC{ch}:DATA:STIM?"


class _KeysightPna(Dialect):
    def _define(self, ch: int, index: int, parameter: str) -> str:
        return f":CALC{ch}:PAR:DEF:EXT '{TRACE_PREFIX}{parameter}','{parameter}'"

    def read_trace(self, ch: int, index: int, parameter: str) -> str:
        return f":CALC{ch}:PAR:SEL '{TRACE_PREFIX}{parameter}';:CALC{ch}:DATA? SDATA"

    def stimulus(self, ch: int) -> str:
        return f":SENS{ch}:X?"


class _KeysightEna(Dialect):
    # The ENA sweeps on a bus trigger while "initiated" (INIT:CONT ON): TRIG:SING + *OPC? is the
    # synchronised single sweep. Traces are numbered (PAR1, PAR2), not named.
    def _single_sweep_mode(self, ch: int) -> list[str]:
        return [":TRIG:SOUR BUS", f":INIT{ch}:CONT ON"]

    def data_format(self, bits: int) -> list[str]:
        return [":FORM:DATA REAL32" if bits == 32 else ":FORM:DATA REAL"]

    def define_traces(self, vna: "ScpiVna", catalog: str) -> list[str]:
        ch = vna.channel
        commands = [f":CALC{ch}:PAR:COUN {len(vna.parameters)}"]
        commands += [f":CALC{ch}:PAR{i}:DEF {p}" for i, p in enumerate(vna.parameters, start=1)]
        return commands

    def catalog_query(self, ch: int) -> str | None:
        return None

    def trigger(self, ch: int) -> str:
        return ":TRIG:SING;*OPC?"

    def read_trace(self, ch: int, index: int, parameter: str) -> str:
        return f":CALC{ch}:PAR{index}:SEL;:CALC{ch}:DATA:SDAT?"

    def stimulus(self, ch: int) -> str:
        return f":SENS{ch}:FREQ:DATA?"


DIALECTS: dict[str, Dialect] = {
    "rohde-schwarz": Dialect("rohde-schwarz", "Rohde & Schwarz ZNB, ZND, ZNA, ZVA"),
    "keysight-ena": _KeysightEna("keysight-ena", "Keysight ENA E5071C, E5063A"),
    "keysight-pna": _KeysightPna("keysight-pna", "Keysight PNA/PNA-X N52xx, E5080 (PNA command set)"),
}


def _catalog_names(reply: str) -> list[str]:
    items = [item.strip() for item in reply.strip().strip("'\"").split(",")]
    return items[0::2]


_DEFAULTS = defaults(ScpiVnaParams)


class ScpiVna(Vna):
    """A network analyzer over SCPI (PyVISA): one synchronised single sweep per measurement."""

    Params = ScpiVnaParams

    def __init__(
        self,
        resource: str,
        dialect: str = _DEFAULTS["dialect"],
        start_mhz: float | None = _DEFAULTS["start_mhz"],
        stop_mhz: float | None = _DEFAULTS["stop_mhz"],
        points: int | None = _DEFAULTS["points"],
        if_bandwidth_hz: float | None = _DEFAULTS["if_bandwidth_hz"],
        channel: int = _DEFAULTS["channel"],
        bits: int = _DEFAULTS["bits"],
        measure_s21: bool = _DEFAULTS["measure_s21"],
        timeout_s: float = _DEFAULTS["timeout_s"],
        sweep_timeout_s: float = _DEFAULTS["sweep_timeout_s"],
        open_timeout_s: float = _DEFAULTS["open_timeout_s"],
        retries: int = _DEFAULTS["retries"],
        retry_delay_s: float = _DEFAULTS["retry_delay_s"],
        visa_library: str = _DEFAULTS["visa_library"],
        require_correction: bool = _DEFAULTS["require_correction"],
        grid_tolerance_hz: float = _DEFAULTS["grid_tolerance_hz"],
    ):
        if start_mhz is not None and stop_mhz is not None and not stop_mhz > start_mhz:
            raise BenchConfigError(f"scpi-vna: stop_mhz {stop_mhz} must exceed start_mhz {start_mhz}")
        self.resource = resource
        self.dialect = DIALECTS[dialect]
        self.start_mhz, self.stop_mhz, self.points = start_mhz, stop_mhz, points
        self.if_bandwidth_hz = if_bandwidth_hz
        self.channel = channel
        self.bits = bits
        self.parameters = ("S11", "S21") if measure_s21 else ("S11",)
        self.timeout_s, self.sweep_timeout_s, self.open_timeout_s = timeout_s, sweep_timeout_s, open_timeout_s
        self.retries, self.retry_delay_s = retries, retry_delay_s
        self.visa_library = visa_library
        self.require_correction = require_correction
        self.grid_tolerance_hz = float(grid_tolerance_hz)
        self.identity: str | None = None
        self.state: dict = {}  # what check_state() read back
        self._rm = None
        self._res = None
        self._frequencies_mhz: np.ndarray | None = None

    def use_grid(self, start_mhz: float, stop_mhz: float, points: int) -> None:
        """Sweep this grid (a bench takes its filter model's grid when the recipe gives none)."""
        if self.start_mhz is None:
            self.start_mhz = float(start_mhz)
        if self.stop_mhz is None:
            self.stop_mhz = float(stop_mhz)
        if self.points is None:
            self.points = int(points)

    # -- connection -----------------------------------------------------------------------------
    def connect(self) -> None:
        if self._res is not None:
            return
        try:
            import pyvisa
        except ImportError as exc:  # pragma: no cover - a dependency of tunekit
            raise BenchConfigError("scpi-vna needs PyVISA: pip install pyvisa pyvisa-py") from exc
        try:
            if self._rm is None:
                self._rm = pyvisa.ResourceManager(self.visa_library)
            self._res = self._rm.open_resource(
                self.resource,
                open_timeout=int(self.open_timeout_s * 1000),
                timeout=int(self.timeout_s * 1000),
                read_termination="\n",
                write_termination="\n",
            )
        except pyvisa.errors.VisaIOError as exc:
            self._res = None
            raise VnaConnectionError(f"VNA {self.resource}: cannot connect ({exc.abbreviation}); is it on and reachable?") from None
        except (OSError, Exception) as exc:  # pyvisa-py raises a bare Exception for a refused socket
            self._res = None
            if isinstance(exc, VnaError):
                raise
            raise VnaConnectionError(f"VNA {self.resource}: cannot connect ({exc}); is it on and listening?") from None
        self._nodelay()
        try:
            self._setup()
        except VnaError:
            self._discard()
            raise

    def _socket(self) -> socket.socket | None:
        """The raw socket under a pyvisa-py TCPIP::SOCKET session (None for other backends)."""
        try:
            session = self._rm.visalib.sessions[self._res.session]
        except (AttributeError, KeyError, TypeError):
            return None
        sock = getattr(session, "interface", None)
        return sock if isinstance(sock, socket.socket) else None

    def _nodelay(self) -> None:
        sock = self._socket()
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def nodelay(self) -> bool | None:
        """Is Nagle off on the socket (None when the backend hides it)?"""
        sock = self._socket()
        return None if sock is None else bool(sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))

    def _setup(self) -> None:
        self.identity = self._query("*IDN?").strip()
        commands = self.dialect.setup(self)
        catalog_query = self.dialect.catalog_query(self.channel)
        catalog = self._query(catalog_query) if catalog_query else ""
        commands += self.dialect.define_traces(self, catalog)
        for command in commands:
            self._write(command)
        self._frequencies_mhz = None
        self.check_state(during="set-up (" + "; ".join(commands) + ")")
        if self.bits != 64:
            for command in self.dialect.data_format(self.bits):
                self._write(command)
            self.check_errors(during=f"set-up (traces in REAL,{self.bits})")

    def commanded_grid_mhz(self) -> np.ndarray | None:
        """``(P,)`` the linear grid the analyzer was told to sweep (None when it keeps its own)."""
        if self.start_mhz is None or self.stop_mhz is None or self.points is None:
            return None
        return np.linspace(self.start_mhz, self.stop_mhz, self.points)  # float64, exact end points

    def check_state(self, during: str = "a state check") -> dict:
        """Read back the stimulus (REAL,64), sweep type, IF bandwidth and correction; stop on a difference.

        Returns the state read (also kept in ``state`` and in ``describe()``).

        Raises:
            VnaStateError: the grid, the sweep type or the IF bandwidth differ from what was asked, or
                the correction is off while ``require_correction``.
            VnaBlockError: the stimulus is not an ascending grid.
        """
        current_bits = self.bits
        if self._frequencies_mhz is not None and self.bits != 64:  # after set-up: traces are in REAL,bits
            for command in self.dialect.data_format(64):
                self._write(command)
        try:
            read_back = self._read_block(self.dialect.stimulus(self.channel), bits=64) / 1e6
            replies = {name: self._query(query).strip() for name, query in self.dialect.state_queries(self.channel).items()}
        finally:
            if self._frequencies_mhz is not None and current_bits != 64:
                for command in self.dialect.data_format(current_bits):
                    self._write(command)
        self.check_errors(during=during)
        f = read_back
        if f.ndim != 1 or f.shape[0] < 2 or not np.all(np.diff(f) > 0):
            raise VnaBlockError(f"VNA {self.resource}: the stimulus (frequency) data are not an ascending grid: {f[:4]}...")
        differences: dict[str, dict] = {}
        sweep_type = replies["sweep_type"].strip("'\"").upper()
        if not sweep_type.startswith("LIN"):
            differences["sweep type"] = {"asked": "LIN", "read_back": sweep_type}
        grid = self.commanded_grid_mhz()
        grid_error_hz = None
        if self.points is not None and f.shape[0] != self.points:
            differences["points"] = {"asked": self.points, "read_back": int(f.shape[0])}
        elif grid is not None:
            error = np.abs(f - grid) * 1e6
            worst = int(np.argmax(error))
            grid_error_hz = float(error[worst])
            if grid_error_hz > self.grid_tolerance_hz:
                differences["frequency grid"] = {
                    "asked": f"{grid[worst]:.6f} MHz at point {worst}", "read_back": f"{f[worst]:.6f} MHz",
                    "off_hz": grid_error_hz}
        else:
            for name, want, got in (("start_mhz", self.start_mhz, f[0]), ("stop_mhz", self.stop_mhz, f[-1])):
                if want is not None and abs(got - want) * 1e6 > self.grid_tolerance_hz:
                    differences[name] = {"asked": want, "read_back": float(got)}
        try:
            bandwidth = float(replies["if_bandwidth_hz"])
        except ValueError:
            raise VnaBlockError(f"VNA {self.resource}: the IF bandwidth query answered {replies['if_bandwidth_hz']!r}, "
                                "not a number") from None
        if self.if_bandwidth_hz is not None and abs(bandwidth - self.if_bandwidth_hz) > 1e-6 * self.if_bandwidth_hz:
            differences["IF bandwidth"] = {"asked": self.if_bandwidth_hz, "read_back": bandwidth}
        correction = replies["correction"].strip("'\"").upper() in ("1", "+1", "ON")
        self.state = {"sweep_type": sweep_type, "points": int(f.shape[0]), "start_mhz": float(f[0]), "stop_mhz": float(f[-1]),
                      "grid_error_hz": grid_error_hz, "if_bandwidth_hz": bandwidth, "correction": correction}
        if differences:
            listed = "; ".join(f"{name}: asked {d['asked']}, the instrument reads back {d['read_back']}"
                               for name, d in differences.items())
            raise VnaStateError(
                f"VNA {self.resource} sweeps otherwise than it was set up during {during} ({listed}). The spec is judged "
                "on the commanded grid, so tunekit will not measure until they agree: check the channel's sweep set-up "
                "on the instrument (sweep type linear, the start/stop/points and IF bandwidth of the bench file), or "
                "give the values the instrument accepts", differences)
        if self.require_correction and not correction:
            raise VnaStateError(
                f"VNA {self.resource}: error correction is off on channel {self.channel} (SENS{self.channel}:CORR:STAT? "
                "answered 0) and require_correction = true: calibrate the channel at the filter's ports (or recall the "
                "calibration) before tuning", {"correction": {"asked": True, "read_back": False}})
        self._frequencies_mhz = grid if grid is not None else f
        return dict(self.state)

    def close(self) -> None:
        self._discard()
        if self._rm is not None:
            try:
                self._rm.close()
            except Exception:
                pass
            self._rm = None

    def _discard(self) -> None:
        if self._res is not None:
            try:
                self._res.close()
            except Exception:
                pass
            self._res = None

    def reconnect(self) -> None:
        self._discard()
        self.connect()

    @property
    def frequencies_mhz(self) -> np.ndarray:
        if self._frequencies_mhz is None:
            raise VnaError(f"VNA {self.resource}: not connected yet, so its frequency grid is unknown")
        return self._frequencies_mhz

    def describe(self) -> dict:
        return {"kind": "scpi-vna", "resource": self.resource, "dialect": self.dialect.name, "identity": self.identity,
                "channel": self.channel, "bits": self.bits, "byte_order": "SWAP", "parameters": list(self.parameters),
                "state": dict(self.state)}

    # -- measuring ------------------------------------------------------------------------------
    def measure(self) -> VnaSweep:
        """One synchronised sweep; reconnects and repeats on transport faults, up to ``retries`` times.

        Raises:
            VnaTimeoutError, VnaConnectionError, VnaBlockError: the last fault once retries are spent.
            VnaInstrumentError: the instrument's error queue was not empty after the sweep.
        """
        failures: list[str] = []
        for attempt in range(1, self.retries + 2):
            try:
                if self._res is None:
                    self.connect()
                sweep = self._measure_once()
                sweep.attempts = attempt
                return sweep
            except (VnaTimeoutError, VnaConnectionError, VnaBlockError) as exc:
                failures.append(f"attempt {attempt}: {exc}")
                self._discard()
                if attempt > self.retries:
                    detail = "; ".join(failures)
                    raise type(exc)(f"VNA {self.resource}: measurement failed after {attempt} attempts "
                                    f"({self.retries} reconnects): {detail}") from None
                time.sleep(self.retry_delay_s * (2 ** (attempt - 1)))
        raise AssertionError("unreachable")

    def _measure_once(self) -> VnaSweep:
        t0 = time.perf_counter()
        reply = self._query(self.dialect.trigger(self.channel), timeout_s=self.sweep_timeout_s, what="the sweep (*OPC?)")
        if reply.strip() not in ("1", "+1"):
            raise VnaBlockError(f"VNA {self.resource}: *OPC? answered {reply!r}, expected 1")
        t1 = time.perf_counter()
        traces = {}
        for index, parameter in enumerate(self.parameters, start=1):
            values = self._read_block(self.dialect.read_trace(self.channel, index, parameter))
            traces[parameter] = scpi.deinterleave(values, where=parameter)
        t2 = time.perf_counter()
        self.check_errors(during="the sweep")
        t3 = time.perf_counter()
        f = self.frequencies_mhz
        for parameter, z in traces.items():
            if z.shape != f.shape:
                raise VnaBlockError(f"VNA {self.resource}: {parameter} has {z.shape[0]} points, the sweep has {f.shape[0]}")
        return VnaSweep(f, traces["S11"], traces.get("S21"),
                        {"sweep": t1 - t0, "transfer": t2 - t1, "errors": t3 - t2, "total": t3 - t0})

    def check_errors(self, during: str = "") -> None:
        """Drain ``SYST:ERR?``; raise VnaInstrumentError when the queue held anything."""
        errors: list[tuple[int, str]] = []
        for _ in range(20):  # the queue is finite; a misbehaving device must not loop us
            reply = self._query(":SYST:ERR?")
            try:
                code, text = scpi.parse_error(reply)
            except ValueError:
                raise VnaBlockError(f"VNA {self.resource}: SYST:ERR? answered {reply!r}, not 'code,\"text\"'") from None
            if code == 0:
                break
            errors.append((code, text))
        if errors:
            listed = "; ".join(f"{c},\"{t}\"" for c, t in errors)
            where = f" during {during}" if during else ""
            raise VnaInstrumentError(f"VNA {self.resource} reported {len(errors)} error(s){where}: {listed}", errors)

    # -- I/O ------------------------------------------------------------------------------------
    def _write(self, command: str) -> None:
        try:
            self._res.write(command)
        except Exception as exc:
            raise self._transport_error(exc, command) from None

    def _query(self, command: str, timeout_s: float | None = None, what: str | None = None) -> str:
        try:
            self._res.write(command)
            if timeout_s is not None:
                self._res.timeout = int(timeout_s * 1000)
            try:
                return self._res.read()
            finally:
                if timeout_s is not None:
                    self._res.timeout = int(self.timeout_s * 1000)
        except Exception as exc:
            raise self._transport_error(exc, what or command) from None

    def _read_block(self, command: str, bits: int | None = None) -> np.ndarray:
        """Send a query whose reply is a definite-length block; its values (float64; ``bits`` as sent, default ``self.bits``)."""
        expected = None
        try:
            self._res.write(command)
            head = bytes(self._res.read_bytes(2))
            header_length, _ = scpi.block_header_length(head, self._where(command))
            head += bytes(self._res.read_bytes(header_length - 2))
            _, expected = scpi.block_header_length(head, self._where(command))
            payload = bytes(self._res.read_bytes(expected)) if expected else b""
            end = bytes(self._res.read_bytes(1))
        except VnaError:
            raise
        except Exception as exc:
            error = self._transport_error(exc, command)
            if expected is not None:
                error = type(error)(f"{error} (binary block truncated: header announced {expected} bytes)")
            raise error from None
        if end != b"\n":
            raise VnaBlockError(f"VNA {self.resource}: the block from {command!r} is not followed by the terminator "
                                f"(got {end!r}); its length field does not match the data sent")
        return scpi.decode_values(payload, bits or self.bits, "SWAP", self._where(command))

    def _where(self, command: str) -> str:
        return f"{command!r} from {self.resource}"

    def _transport_error(self, exc: Exception, what: str) -> VnaError:
        import pyvisa

        if isinstance(exc, pyvisa.errors.VisaIOError) and exc.error_code == pyvisa.constants.StatusCode.error_timeout:
            if self._peer_closed():
                return VnaConnectionError(f"VNA {self.resource}: the connection dropped while waiting for {what}")
            return VnaTimeoutError(f"VNA {self.resource}: no reply to {what} within the timeout")
        if isinstance(exc, OSError | pyvisa.errors.VisaIOError | pyvisa.errors.InvalidSession | AttributeError):
            return VnaConnectionError(f"VNA {self.resource}: the connection failed during {what} ({exc})")
        return VnaError(f"VNA {self.resource}: {type(exc).__name__} during {what}: {exc}")

    def _peer_closed(self) -> bool:
        sock = self._socket()
        if sock is None:
            return False
        try:
            data = sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except BlockingIOError:
            return False
        except OSError as exc:
            return exc.errno in (errno.ECONNRESET, errno.EPIPE, errno.ENOTCONN)
        return data == b""
