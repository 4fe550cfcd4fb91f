"""SCPI pieces shared by the VNA client and the loopback VNA server.

- IEEE 488.2 *definite-length arbitrary blocks*: ``#`` + one digit ``n`` + ``n`` digits giving the
  byte count + the bytes (+ the message terminator). ``encode_block``/``block_header_length``
  write and parse them with PyVISA's own ``pyvisa.util`` functions (adding the checks and messages
  of a client that reads the header in two steps); ``decode_values`` reads the values with the byte
  order explicit (``FORM:BORD NORM`` is big-endian, ``SWAP`` little-endian).
- ``SYST:ERR?`` replies: ``-113,"Undefined header"`` -> ``(-113, "Undefined header")``.
- Mnemonic matching for the server: each node of a header matches its short form (the capitals of
  ``FREQuency``) or its long form, case-insensitively, with an optional numeric suffix.
"""

from __future__ import annotations

import re

import numpy as np
from pyvisa import util as visa_util

from tunekit.hardware.errors import VnaBlockError

BYTE_ORDERS = ("NORM", "SWAP")
"""``NORM``: big-endian (IEEE 488.2 default); ``SWAP``: little-endian (x86 order, no swap on a PC)."""


def value_dtype(bits: int, byte_order: str) -> np.dtype:
    """numpy dtype of REAL,32 / REAL,64 values in the given SCPI byte order."""
    if bits not in (32, 64):
        raise ValueError(f"binary values are REAL,32 or REAL,64, got {bits} bits")
    if byte_order not in BYTE_ORDERS:
        raise ValueError(f"byte order must be NORM or SWAP, got {byte_order!r}")
    return np.dtype(("<" if byte_order == "SWAP" else ">") + ("f4" if bits == 32 else "f8"))


def encode_block(payload: bytes) -> bytes:
    """``#<n><length><payload>`` (definite length; no terminator)."""
    if len(str(len(payload))) > 9:  # IEEE 488.2 allows 1-9 length digits (PyVISA also writes hex A-F)
        raise ValueError("a definite-length block holds at most 999,999,999 bytes")
    return visa_util.to_ieee_block(bytes(payload), "s")


def block_header_length(head: bytes, where: str = "") -> tuple[int, int]:
    """Parse the start of a block.

    Args:
        head: at least the first two bytes (``#n``); more when ``n`` digits follow.
        where: what was asked (for the message), e.g. ``"CALC1:DATA? SDAT from TCPIP::..."``.

    Returns:
        ``(header_bytes, payload_bytes)``; ``header_bytes`` is ``2 + n``. Needs ``2 + n`` bytes of
        ``head``: call with 2 bytes first, then with the full header.

    Raises:
        VnaBlockError: no ``#``, an indefinite block (``#0``), or non-digit length characters.
    """
    suffix = f" (reply to {where})" if where else ""
    if len(head) < 2 or head[:1] != b"#":
        raise VnaBlockError(f"garbled binary block{suffix}: expected '#<digit>' at the start, got {bytes(head[:16])!r}")
    digits = head[1:2]
    if not digits.isdigit():
        raise VnaBlockError(f"garbled binary block{suffix}: '#' must be followed by a digit, got {bytes(head[:16])!r}")
    n = int(digits)
    if n == 0:
        raise VnaBlockError(f"indefinite-length block (#0){suffix} is not supported; the VNA must send definite blocks")
    if len(head) < 2 + n:
        return 2 + n, -1
    length = head[2 : 2 + n]
    if not length.isdigit():
        raise VnaBlockError(f"garbled binary block{suffix}: length field {bytes(length)!r} is not {n} digits")
    offset, payload_bytes = visa_util.parse_ieee_block_header(bytes(head[: 2 + n]), length_before_block=0,
                                                              raise_on_late_block=True)
    return offset, payload_bytes


def decode_values(payload: bytes, bits: int, byte_order: str, where: str = "") -> np.ndarray:
    """float64 values of a REAL,32/64 payload; a size that is no multiple of the value is an error."""
    dtype = value_dtype(bits, byte_order)
    if len(payload) % dtype.itemsize:
        raise VnaBlockError(
            f"binary block of {len(payload)} bytes{f' (reply to {where})' if where else ''} is no whole number "
            f"of REAL,{bits} values; the block is truncated or the data format is not what was set"
        )
    return np.frombuffer(payload, dtype=dtype).astype(np.float64)


def encode_values(values: np.ndarray, bits: int, byte_order: str) -> bytes:
    return np.ascontiguousarray(values, dtype=value_dtype(bits, byte_order)).tobytes()


def interleave(z: np.ndarray) -> np.ndarray:
    """``(P,)`` complex -> ``(2P,)`` real: re0, im0, re1, im1, ... (the SDATa layout)."""
    out = np.empty(2 * z.shape[0], dtype=np.float64)
    out[0::2], out[1::2] = z.real, z.imag
    return out


def deinterleave(values: np.ndarray, where: str = "") -> np.ndarray:
    """``(2P,)`` real re/im pairs -> ``(P,)`` complex."""
    if values.shape[0] % 2:
        raise VnaBlockError(f"complex trace data{f' ({where})' if where else ''} has an odd number of values ({values.shape[0]})")
    return values[0::2] + 1j * values[1::2]


_ERROR = re.compile(r'^\s*([+-]?\d+)\s*,\s*"?(.*?)"?\s*$', re.S)


def parse_error(reply: str) -> tuple[int, str]:
    """``'-113,"Undefined header"'`` -> ``(-113, 'Undefined header')``; ``0`` means no error."""
    match = _ERROR.match(reply)
    if not match:
        raise ValueError(f"not a SYST:ERR? reply: {reply!r}")
    return int(match.group(1)), match.group(2)


# -- header matching (server side) ----------------------------------------------------------------

_NODE = re.compile(r"^([A-Za-z_*]+?)(\d*)(\??)$")


def mnemonic(long_form: str) -> tuple[str, str]:
    """``'FREQuency'`` -> ``('FREQ', 'FREQUENCY')``."""
    short = "".join(c for c in long_form if c.isupper() or c in "*?")
    return (short or long_form.upper()), long_form.upper()


def split_header(header: str) -> list[tuple[str, int | None]]:
    """``':SENS1:FREQ:STAR'`` -> ``[('SENS', 1), ('FREQ', None), ('STAR', None)]`` (upper-cased)."""
    nodes = []
    for part in header.strip().lstrip(":").split(":"):
        match = _NODE.match(part)
        if not match:
            raise ValueError(f"bad header node {part!r}")
        nodes.append((match.group(1).upper(), int(match.group(2)) if match.group(2) else None))
    return nodes


def node_matches(token: str, pattern: str) -> bool:
    """Does an upper-cased header token match a mnemonic like ``'FREQuency'``?"""
    short, long = mnemonic(pattern)
    return token == short or token == long
