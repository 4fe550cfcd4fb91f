"""scpi-vna against the loopback VNA: each dialect, both precisions, what goes over the wire."""

import numpy as np
import pytest
import torch

from tunekit.hardware.loopback import LoopbackUnit, ScpiVnaServer
from tunekit.hardware.scpi_vna import ScpiVna

from .conftest import FAST_VNA


@pytest.fixture
def unit(easy2):
    positions = np.array([0.4, -0.7])
    return LoopbackUnit(easy2, unit_seed=5, screws=lambda: positions)


def expected(easy2, unit):
    sweep = easy2.measure(torch.tensor([[0.4, -0.7]], dtype=torch.float64), unit.units)
    return sweep.s11[0].numpy(), sweep.s21[0].numpy()


@pytest.mark.parametrize("dialect", ["rohde-schwarz", "keysight-ena", "keysight-pna"])
@pytest.mark.parametrize("bits", [32, 64])
def test_each_dialect_reads_complex_s11_and_s21(easy2, unit, dialect, bits):
    with ScpiVnaServer(unit, persona=dialect, lifetime_s=30) as server:
        vna = ScpiVna(f"TCPIP::127.0.0.1::{server.port}::SOCKET", dialect=dialect, bits=bits, **FAST_VNA)
        try:
            vna.connect()
            sweep = vna.measure()
        finally:
            vna.close()
        s11, s21 = expected(easy2, unit)
        tolerance = 1e-6 if bits == 32 else 1e-12
        np.testing.assert_allclose(sweep.frequencies_mhz, easy2.frequencies_mhz.numpy(), rtol=1e-12)
        np.testing.assert_allclose(sweep.s11, s11, atol=tolerance)
        np.testing.assert_allclose(sweep.s21, s21, atol=tolerance)
        assert server.byte_order == "SWAP" and server.data_format == bits
        assert not server.errors


def test_one_synchronised_sweep_and_no_device_clear_per_measurement(unit):
    with ScpiVnaServer(unit, lifetime_s=30) as server:
        vna = ScpiVna(f"TCPIP::127.0.0.1::{server.port}::SOCKET", **FAST_VNA)
        vna.connect()
        try:
            assert vna.nodelay() is True  # Nagle off on the raw socket
            server.commands.clear()
            vna.measure()
            assert list(server.commands) == [
                ":INIT1:IMM", "*OPC?",
                ":CALC1:PAR:SEL 'TK_S11'", ":CALC1:DATA? SDAT",
                ":CALC1:PAR:SEL 'TK_S21'", ":CALC1:DATA? SDAT",
                ":SYST:ERR?",
            ]
            assert server.stats["sweeps"] == 1 + 0  # set-up reads the stimulus only
        finally:
            vna.close()


def test_sweep_setup_is_sent_and_checked(unit):
    with ScpiVnaServer(unit, lifetime_s=30) as server:
        vna = ScpiVna(f"TCPIP::127.0.0.1::{server.port}::SOCKET", start_mhz=725.0, stop_mhz=753.0, points=57, **FAST_VNA)
        vna.connect()
        try:
            assert server.points == 57 and server.start_hz == 725e6 and not server.continuous
            f = vna.frequencies_mhz
            assert f.shape == (57,) and f[0] == pytest.approx(725.0) and f[-1] == pytest.approx(753.0)
            assert vna.measure().s11.shape == (57,)
            assert "Rohde-Schwarz" in vna.identity
        finally:
            vna.close()


def test_traces_are_not_defined_twice_on_reconnect(unit):
    with ScpiVnaServer(unit, lifetime_s=30) as server:
        vna = ScpiVna(f"TCPIP::127.0.0.1::{server.port}::SOCKET", **FAST_VNA)
        vna.connect()
        vna.reconnect()  # would raise VnaInstrumentError (-114) if SDEF were repeated
        vna.measure()
        vna.close()
        assert sorted(server.traces) == ["TK_S11", "TK_S21", "Trc1"]


def test_unknown_command_lands_in_the_error_queue(unit):
    with ScpiVnaServer(unit, lifetime_s=30) as server:
        server.execute(":SENS1:FROBNICATE 3")
        assert server.execute(":SYST:ERR?") == b'-113,"Undefined header"\n'
        assert server.execute("SYST:ERR?") == b'+0,"No error"\n'
        # SCPI paths: after ';' a header continues the previous branch
        server.execute(":SENS1:FREQ:STAR 730e6;STOP 750MHz")
        assert (server.start_hz, server.stop_hz) == (730e6, 750e6)
