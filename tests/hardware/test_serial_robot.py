"""serial-robot against the fake GRBL robot (pyserial socket:// URL)."""

import numpy as np
import pytest

from tunekit.hardware.errors import RobotAlarmError, RobotRefusedError, RobotTimeoutError
from tunekit.hardware.loopback import GrblServer
from tunekit.hardware.serial_robot import SerialRobot, parse_status

from .conftest import FAST_ROBOT


@pytest.fixture
def grbl():
    with GrblServer(axes="XYZ", start=[90.0, -45.0, 0.0], travel=(-600, 600), lifetime_s=30) as server:
        yield server


@pytest.fixture
def robot(grbl):
    r = SerialRobot(f"socket://127.0.0.1:{grbl.port}", axes=["X", "Y", "Z"], **FAST_ROBOT)
    r.connect()
    yield r
    r.close()


def test_status_reports_parse():
    assert parse_status("<Idle|MPos:1.000,-2.500,0.000|FS:0,0>") == ("Idle", {"MPos": [1.0, -2.5, 0.0], "FS": [0.0, 0.0]})
    assert parse_status("<Hold:0|MPos:0,0,0>")[0] == "Hold:0"
    assert parse_status("ok") is None


def test_positions_are_machine_units_over_units_per_screw(robot):
    np.testing.assert_allclose(robot.positions(), [0.5, -0.25, 0.0])


def test_relative_move_waits_for_motion_complete(robot, grbl):
    move = robot.move(np.array([0.25, -0.5, 0.0]))
    assert grbl.lines[-1] == "G91 G0 X45.000 Y-90.000"  # one axis per screw, unmoved axes left out
    assert grbl.state == "Idle"  # returned only once the status said Idle
    np.testing.assert_allclose(move.positions, [0.75, -0.75, 0.0])
    np.testing.assert_allclose(grbl.machine_position(), [135.0, -135.0, 0.0])


def test_a_zero_move_sends_nothing(robot, grbl):
    count = len(grbl.lines)
    robot.move(np.zeros(3))
    assert len(grbl.lines) == count


def test_refused_move_names_the_error(robot, grbl):
    grbl.faults.arm("refuse_move")
    with pytest.raises(RobotRefusedError, match=r"error:20 .*nothing moved"):
        robot.move(np.array([0.1, 0, 0]))
    np.testing.assert_allclose(robot.positions(), [0.5, -0.25, 0.0])


def test_soft_limit_alarm_then_locked_until_unlock(robot, grbl):
    with pytest.raises(RobotAlarmError, match="ALARM:2") as info:
        robot.move(np.array([4.0, 0, 0]))  # 90 + 720 > 600
    assert info.value.code == 2
    with pytest.raises(RobotRefusedError, match="error:9"):
        robot.move(np.array([0.1, 0, 0]))
    robot.unlock()
    robot.move(np.array([0.1, 0, 0]))
    np.testing.assert_allclose(robot.positions(), [0.6, -0.25, 0.0])


def test_hard_limit_alarm_mid_move(robot, grbl):
    grbl.faults.arm("alarm_during_move")
    with pytest.raises(RobotAlarmError, match="Alarm|ALARM:1"):
        robot.move(np.array([1.0, 0, 0]))
    assert grbl.state == "Alarm"
    assert robot.positions()[0] == pytest.approx(1.0, abs=1e-3)  # stopped half way


def test_a_move_that_never_ends_is_stopped(robot, grbl):
    robot.motion_timeout_s = 0.2
    grbl.faults.arm("stall_move")
    with pytest.raises(RobotTimeoutError, match="did not complete.*stopped"):
        robot.move(np.array([0.2, 0, 0]))
    assert grbl.state == "Idle" and not grbl._queue  # feed hold + reset flushed it, no ALARM:3


def test_feed_hold_stops_motion(grbl):
    slow = SerialRobot(f"socket://127.0.0.1:{grbl.port}", axes=["X", "Y", "Z"], **FAST_ROBOT)
    slow.connect()
    try:
        grbl.rate = 100.0  # a 1-second move
        slow.command("G91 G0 X100")
        slow.stop()
        stopped = grbl.machine_position()
        assert 90.0 < stopped[0] < 190.0 and grbl.state != "Alarm"
        assert np.allclose(grbl.machine_position(), stopped)  # and it stays still
    finally:
        slow.close()


def test_homing(robot):
    np.testing.assert_allclose(robot.home(), [0, 0, 0])
