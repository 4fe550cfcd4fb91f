"""Faults a bench must survive, each against the loopback bench and bounded in time.

For each: the unit is left still, the journal is complete up to the fault (its last record names
the error), the message says what happened (a TunekitError subclass), and the run resumes.
"""

import time

import numpy as np
import pytest

from tunekit.errors import TunekitError
from tunekit.hardware.errors import (
    RobotAlarmError,
    RobotConnectionError,
    RobotRefusedError,
    RobotTimeoutError,
    SoftLimitError,
    VnaBlockError,
    VnaConnectionError,
    VnaInstrumentError,
    VnaTimeoutError,
)
from tunekit.hardware.journal import read_journal


def assert_still(loop):
    """No motion planned or running, and the screws do not creep."""
    assert not loop.robot._queue and loop.robot.state != "Run"
    before = loop.screws()
    time.sleep(0.02)
    np.testing.assert_array_equal(loop.screws(), before)


def assert_journal_ends_with_fault(bench, error: type, during: str):
    journal = read_journal(bench.journal.folder)
    assert [r["seq"] for r in journal] == list(range(1, len(journal) + 1))  # nothing lost before it
    fault = journal[-1]
    assert fault["type"] == "fault" and fault["error"] == error.__name__ and fault["during"] == during
    assert fault["positions"] is not None
    return journal


def step(bench):
    bench.move(np.array([0.05, -0.05]))
    return bench.measure()


# -- VNA ------------------------------------------------------------------------------------------


def test_connection_dropped_mid_sweep_is_retried(bench, loop):
    step(bench)
    loop.vna.faults.arm("drop_mid_block")
    sweep = bench.measure()  # the first read loses the connection half way through a block
    assert sweep.attempts == 2 and loop.vna.faults.fired == ["drop_mid_block"]
    assert read_journal(bench.journal.folder)[-1]["attempts"] == 2


def test_connection_dropped_for_good_is_reported_then_resumed(bench, loop):
    step(bench)
    loop.vna.faults.arm("drop_mid_block", times=2)  # more than retries = 1
    with pytest.raises(VnaConnectionError, match="after 2 attempts.*connection dropped"):
        bench.measure()
    assert_still(loop)
    assert_journal_ends_with_fault(bench, VnaConnectionError, "measure")
    assert step(bench).attempts == 1  # resumes: the next measurement reconnects


def test_cable_pulled_between_measurements(bench, loop):
    bench.measure()
    loop.vna.drop_connections()
    assert bench.measure().attempts == 2


def test_garbled_block(bench, loop):
    step(bench)
    loop.vna.faults.arm("garble_block", times=2)
    with pytest.raises(VnaBlockError, match="garbled binary block.*CALC1:DATA\\? SDAT"):
        bench.measure()
    assert_still(loop)
    assert_journal_ends_with_fault(bench, VnaBlockError, "measure")
    loop.vna.faults.arm("garble_block", times=1)
    assert step(bench).attempts == 2  # one garbled block: reconnect, sweep again


def test_truncated_block(bench, loop):
    step(bench)
    loop.vna.faults.arm("truncate_block", times=2)
    with pytest.raises(VnaTimeoutError, match="truncated"):
        bench.measure()
    assert_still(loop)
    assert_journal_ends_with_fault(bench, VnaTimeoutError, "measure")
    step(bench)


def test_vna_error_in_the_queue(bench, loop):
    step(bench)
    loop.vna.faults.arm("sweep_error")
    with pytest.raises(VnaInstrumentError, match=r'-240,"Hardware error; receiver overload') as info:
        bench.measure()
    assert info.value.errors == [(-240, "Hardware error; receiver overload at port 2")]
    assert_still(loop)
    assert_journal_ends_with_fault(bench, VnaInstrumentError, "measure")
    step(bench)  # the queue was drained: the next sweep is clean


def test_sweep_timeout(bench, loop):
    step(bench)
    loop.vna.faults.arm("stall_opc", times=2)
    start = time.monotonic()
    with pytest.raises(VnaTimeoutError, match=r"no reply to the sweep \(\*OPC\?\)"):
        bench.measure()
    assert time.monotonic() - start < 3.0  # two sweep timeouts of 0.5 s, bounded
    assert_still(loop)
    assert_journal_ends_with_fault(bench, VnaTimeoutError, "measure")
    step(bench)


def test_vna_gone(make_bench, loop):
    bench = make_bench()
    loop.vna.stop()
    with pytest.raises(VnaConnectionError, match="TCPIP::127.0.0.1"):
        bench.measure()
    assert_journal_ends_with_fault(bench, VnaConnectionError, "measure")


# -- robot ----------------------------------------------------------------------------------------


def test_robot_alarm_mid_move(bench, loop):
    step(bench)
    loop.robot.faults.arm("alarm_during_move")
    with pytest.raises(RobotAlarmError, match="ALARM:1 .*hard limit"):
        bench.move(np.array([0.2, 0.0]))
    assert_still(loop)
    journal = assert_journal_ends_with_fault(bench, RobotAlarmError, "move")
    assert journal[-1]["applied"] == [pytest.approx(0.2), 0.0]
    with pytest.raises(RobotRefusedError, match="locked by ALARM:1"):
        bench.move(np.array([0.05, 0.0]))  # locked until a person clears it
    bench.robot.unlock()  # resume, after checking the unit
    step(bench)


def test_refused_move(bench, loop):
    step(bench)
    before = loop.screws()
    loop.robot.faults.arm("refuse_move")
    with pytest.raises(RobotRefusedError, match="refused 'G91 G0 X9.000 Y-9.000': error:20"):
        step(bench)
    np.testing.assert_allclose(loop.screws(), before)
    assert_still(loop)
    assert_journal_ends_with_fault(bench, RobotRefusedError, "move")
    step(bench)


def test_move_beyond_the_robots_travel(make_bench, loop):
    bench = make_bench(screw_high=10.0, max_move=3.0)  # soft limits wider than the machine
    with pytest.raises(RobotAlarmError, match="ALARM:2 .*exceeds machine travel"):
        for _ in range(3):
            bench.move(np.array([3.0, 0.0]))
    assert_still(loop)
    assert loop.screws()[0] <= 3.5 + 1e-9
    assert_journal_ends_with_fault(bench, RobotAlarmError, "move")


def test_lost_reply_to_a_move(bench, loop):
    loop.robot.faults.arm("silent_move")
    with pytest.raises(RobotTimeoutError, match="no reply to 'G91"):
        step(bench)
    assert_still(loop)
    assert_journal_ends_with_fault(bench, RobotTimeoutError, "move")
    step(bench)


def test_robot_connection_dropped(bench, loop):
    loop.robot.faults.arm("drop_on_move")
    with pytest.raises((RobotConnectionError, RobotTimeoutError), match="robot socket://127.0.0.1") as info:
        step(bench)
    assert_still(loop)
    assert_journal_ends_with_fault(bench, type(info.value), "move")
    bench.reconnect()  # resume
    step(bench)
    assert read_journal(bench.journal.folder)[-4]["type"] == "session"  # session, moving, move, measure


# -- the agent pushes against a limit -------------------------------------------------------------


def test_agent_pushing_against_a_soft_limit(make_bench, loop):
    bench = make_bench(screw_high=[0.5, 3.0])
    for _ in range(8):
        step_record = bench.move(np.array([0.25, 0.0]))
    assert loop.screws()[0] == pytest.approx(0.5, abs=1e-5)
    assert step_record["limited"] == [True, False] and step_record["applied"][0] == pytest.approx(0.0)
    assert_still(loop)

    stopping = make_bench(screw_high=[0.5, 3.0], on_limit="stop")
    with pytest.raises(SoftLimitError, match="R1 to .*limits \\[-3, 0.5\\]"):
        stopping.move(np.array([0.25, 0.0]))
    assert_journal_ends_with_fault(stopping, SoftLimitError, "move")
    stopping.move(np.array([-0.25, 0.0]))  # moving back inside is fine


def test_every_fault_is_a_tunekit_error():
    for error in (VnaConnectionError, VnaTimeoutError, VnaBlockError, VnaInstrumentError, RobotAlarmError,
                  RobotRefusedError, RobotTimeoutError, RobotConnectionError, SoftLimitError):
        assert issubclass(error, TunekitError) and error.exit_code == 1
