"""IEEE 488.2 definite-length blocks and SYST:ERR? replies."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tunekit.hardware import scpi
from tunekit.hardware.errors import VnaBlockError


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), min_size=0, max_size=300),
       st.sampled_from([32, 64]), st.sampled_from(["NORM", "SWAP"]))
def test_block_round_trip(values, bits, order):
    payload = scpi.encode_values(np.asarray(values), bits, order)
    block = scpi.encode_block(payload)
    header, length = scpi.block_header_length(block[:2])
    header, length = scpi.block_header_length(block[:header])
    assert length == len(payload) == len(values) * bits // 8
    np.testing.assert_array_equal(scpi.decode_values(block[header:], bits, order), np.asarray(values, dtype=np.float64))


def test_byte_order_is_explicit():
    # SWAP is little-endian, NORM (the IEEE 488.2 default) big-endian
    assert scpi.encode_values(np.array([1.0]), 32, "SWAP") == np.float32(1.0).tobytes()
    assert scpi.encode_values(np.array([1.0]), 32, "NORM") == np.float32(1.0).byteswap().tobytes()


def test_header_of_known_length():
    assert scpi.block_header_length(b"#3800") == (5, 800)
    assert scpi.block_header_length(b"#3") == (5, -1)  # needs the digits first


@pytest.mark.parametrize("head", [b"12", b"#x", b"#0", b"#3a00"])
def test_garbled_headers_are_named(head):
    with pytest.raises(VnaBlockError, match="block"):
        scpi.block_header_length(head, "CALC1:DATA? SDAT")


def test_a_payload_that_is_no_whole_number_of_values():
    with pytest.raises(VnaBlockError, match="no whole number"):
        scpi.decode_values(b"\x00" * 6, 32, "SWAP")


def test_complex_interleaving():
    z = np.array([1 + 2j, -3 - 4j])
    np.testing.assert_array_equal(scpi.interleave(z), [1, 2, -3, -4])
    np.testing.assert_array_equal(scpi.deinterleave(scpi.interleave(z)), z)


def test_error_replies():
    assert scpi.parse_error('0,"No error"') == (0, "No error")
    assert scpi.parse_error('-113,"Undefined header"') == (-113, "Undefined header")
    assert scpi.parse_error('+0,"No error"') == (0, "No error")
