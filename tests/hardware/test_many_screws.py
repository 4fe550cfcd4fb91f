"""Benches with many screws, as factories build them: several controllers (``robots``) or one
gantry carrying one screwdriver (``gantry-robot``), each against the loopback bench that serves
that layout for every preset."""

import time

import numpy as np
import pytest
from click.testing import CliRunner

from tunekit.cli import cli
from tunekit.errors import RecipeError
from tunekit.hardware.errors import BenchConfigError, RobotAlarmError
from tunekit.hardware.gantry_robot import GantryRobot
from tunekit.hardware.loopback import GantryGrblServer, LoopbackBench
from tunekit.hardware.serial_robot import SerialRobot

from .conftest import FAST_ROBOT, FAST_VNA

UNITS = {"11 screws": ("chebyshev-6", {"coupling_screws": True}), "23 screws": ("cavity-12", {"coupling_screws": True})}


@pytest.fixture(scope="module", params=list(UNITS))
def many(request):
    """The coupling-matrix filter of an 11-screw or a 23-screw unit."""
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    preset, options = UNITS[request.param]
    return CouplingMatrixFilter(preset=preset, dtype="float64", **options)


@pytest.fixture(scope="module")
def chebyshev6():
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    return CouplingMatrixFilter(preset="chebyshev-6", dtype="float64", coupling_screws=True)


def connected(loop, **robot):
    bench = loop.bench(vna=FAST_VNA, robot={**FAST_ROBOT, **robot}, fsync=False)
    bench.resolve_spec()
    bench.connect()
    return bench


@pytest.mark.parametrize("layout", ["controllers", "gantry"])
def test_a_bench_of_many_screws_moves_the_true_screws(many, layout):
    assert many.num_screws in (11, 23)
    with LoopbackBench(filter_model=many, robot_layout=layout, unit_seed=1, start_seed=2, lifetime_s=60) as loop:
        bench = connected(loop)
        try:
            resolution = bench.robot.resolution()
            assert bench.num_screws == many.num_screws and bench.screw_names == many.screw_names
            assert np.all(np.abs(bench.positions() - loop.screws()) <= resolution)
            rng = np.random.default_rng(0)
            for _ in range(3):
                before = loop.screws()
                record = bench.move(rng.uniform(-1.0, 1.0, many.num_screws) * bench.max_move)
                assert np.all(np.abs(loop.screws() - before - record["applied"]) <= resolution)
                assert np.all(np.abs(bench.positions() - loop.screws()) <= resolution)
        finally:
            bench.close()


def test_auto_puts_more_than_six_screws_on_several_controllers_of_at_most_six_axes(many):
    with LoopbackBench(filter_model=many, lifetime_s=5) as loop:
        assert loop.robot_layout == "controllers"
        assert len(loop.robots) == -(-many.num_screws // 6) and all(len(r.axes) <= 6 for r in loop.robots)
        assert sum(len(g) for g in loop.groups) == many.num_screws
        described = loop.describe()
        assert described["robot_ports"] == [r.port for r in loop.robots] and len(set(described["robot_ports"])) == len(loop.robots)
        table = loop.bench_table()["robot"]
        assert table["kind"] == "robots" and [c["url"] for c in table["controllers"]] == [loop.robot_url(k) for k in range(len(loop.robots))]
        assert [n for c in table["controllers"] for n in c["screw_names"]] == many.screw_names


def test_one_loopback_robot_holds_at_most_six_screws(chebyshev6):
    with pytest.raises(BenchConfigError, match="at most 6 axes.*11 screws.*controllers.*gantry"):
        LoopbackBench(filter_model=chebyshev6, robot_layout="single")


# -- several controllers ----------------------------------------------------------------------------


@pytest.fixture
def controllers(chebyshev6):
    with LoopbackBench(filter_model=chebyshev6, robot_layout="controllers", start=np.zeros(11), lifetime_s=60) as loop:
        bench = connected(loop)
        yield loop, bench
        bench.close()


def test_a_move_starts_every_controller_before_waiting_for_any(controllers, monkeypatch):
    loop, bench = controllers
    calls = []
    for k, robot in enumerate(bench.robot.controllers):
        for name in ("start_move", "motion_state"):
            original = getattr(robot, name)
            monkeypatch.setattr(robot, name, lambda *a, _o=original, _n=name, _k=k: calls.append((_n, _k)) or _o(*a))
    bench.move(np.full(11, 0.1))
    assert calls[:2] == [("start_move", 0), ("start_move", 1)]
    assert {k for name, k in calls if name == "motion_state"} == {0, 1}
    assert loop.robots[0].lines[-1] == "G91 G0 X18.000 Y18.000 Z18.000 A18.000 B18.000 C18.000"
    assert loop.robots[1].lines[-1] == "G91 G0 X18.000 Y18.000 Z18.000 A18.000 B18.000"


def test_an_alarm_on_one_controller_stops_the_others_and_names_it(controllers):
    loop, bench = controllers
    loop.robots[0].rate = 200.0  # its 45-degree move takes 0.2 s
    loop.robots[1].faults.arm("alarm_during_move")  # trips half way, after 3 ms
    before = loop.screws()
    with pytest.raises(RobotAlarmError, match=r"robots: controllers\.1 \(serial-robot socket://127\.0\.0\.1:\d+\): .*ALARM:1.*"
                                              r"every controller was stopped") as info:
        bench.move(np.full(11, 0.25))
    assert info.value.code == 1 and info.value.controller == 1
    moved = loop.screws() - before
    assert np.all(moved[:6] < 0.2)  # controller 0 was held well short of its 0.25
    assert not loop.robots[0]._queue and loop.robots[0].state == "Idle"
    assert loop.robots[1].state == "Alarm"
    np.testing.assert_allclose(moved[6:], 0.125, atol=1e-5)


def test_a_move_one_controller_never_finishes_is_stopped_on_every_controller(controllers):
    from tunekit.hardware.errors import RobotTimeoutError

    loop, bench = controllers
    bench.robot.controllers[0].motion_timeout_s = 0.2
    loop.robots[0].faults.arm("stall_move")
    with pytest.raises(RobotTimeoutError, match=r"controllers\.0 .*did not complete within 0\.2 s.*every controller was stopped"):
        bench.move(np.full(11, 0.1))
    assert all(not r._queue and r.state == "Idle" for r in loop.robots)


def test_positions_home_and_describe_combine_the_controllers(controllers):
    loop, bench = controllers
    bench.move(np.linspace(-0.2, 0.2, 11))
    assert np.all(np.abs(bench.robot.positions() - loop.screws()) <= bench.robot.resolution())
    assert bench.robot.limits() is None  # no controller says its travel
    described = bench.robot.describe()
    assert [c["url"] for c in described["controllers"]] == [loop.robot_url(0), loop.robot_url(1)]
    np.testing.assert_allclose(bench.home(), np.zeros(11))
    np.testing.assert_allclose(loop.screws(), np.zeros(11))


# -- the gantry -------------------------------------------------------------------------------------


@pytest.fixture
def gantry(chebyshev6):
    with LoopbackBench(filter_model=chebyshev6, robot_layout="gantry", start=np.zeros(11), lifetime_s=60) as loop:
        bench = connected(loop)
        yield loop, bench
        bench.close()


def test_a_gantry_move_turns_only_the_screws_asked_for(gantry):
    loop, bench = gantry
    before = loop.screws()
    start = len(loop.robot.lines)
    deltas = np.zeros(11)
    deltas[[2, 7]] = [0.2, -0.15]
    bench.move(deltas)
    turned = np.abs(loop.screws() - before) > 1e-12
    assert np.flatnonzero(turned).tolist() == [2, 7]
    np.testing.assert_allclose(loop.screws()[[2, 7]] - before[[2, 7]], [0.2, -0.15], atol=1e-9)
    sent = list(loop.robot.lines)[start:]
    assert sent == ["G90 G0 X75.000 Y25.000", "G90 G0 Z-10.000", "G91 G0 A36.000", "G90 G0 Z0.000",  # nearest first
                    "G90 G0 X100.000 Y50.000", "G90 G0 Z-10.000", "G91 G0 A-27.000", "G90 G0 Z0.000"]
    assert bench.positions() == pytest.approx(loop.screws(), abs=1e-9)


def test_a_gantry_visits_the_screws_nearest_next():
    robot = GantryRobot("socket://127.0.0.1:1", screw_xy_mm=[[0, 0], [100, 0], [10, 0], [50, 0]])
    assert [s for s, _ in robot.plan(np.array([0.1, 0.1, 0.0, 0.1]), from_xy=[60, 0])] == [3, 0, 1]
    assert robot.plan(np.full(4, 1e-7)) == []  # below GRBL's 0.001 degree: nothing to turn


def test_a_gantry_restored_from_given_positions_reports_them_and_counts_on_from_there(gantry):
    loop, bench = gantry
    given = np.linspace(-1.0, 1.0, 11)
    bench.robot.restore_positions(given)
    np.testing.assert_array_equal(bench.positions(), given)
    bench.move(np.full(11, 0.1))
    np.testing.assert_allclose(bench.positions(), given + 0.1, atol=1e-9)
    with pytest.raises(BenchConfigError, match="11 finite positions"):
        bench.robot.restore_positions(np.zeros(3))
    started = GantryRobot("socket://127.0.0.1:1", screw_xy_mm=[[0, 0], [10, 0]], start_positions=[0.5, -0.5])
    assert started.dead_reckoned and started.positions().tolist() == [0.5, -0.5]
    assert GantryRobot("socket://127.0.0.1:1", screw_xy_mm=[[0, 0]]).positions().tolist() == [0.0]


def test_a_gantry_alarm_mid_turn_leaves_the_count_at_the_read_back(gantry, monkeypatch):
    loop, bench = gantry
    robot = bench.robot
    send = robot.grbl.command

    def alarm_on_turn(line, *args, **kwargs):
        if " A" in line:
            loop.robot.faults.arm("alarm_during_move")
        return send(line, *args, **kwargs)

    monkeypatch.setattr(robot.grbl, "command", alarm_on_turn)
    before = loop.screws()
    deltas = np.zeros(11)
    deltas[0] = 0.2
    with pytest.raises(RobotAlarmError, match="ALARM:1"):
        bench.move(deltas)
    assert loop.screws()[0] - before[0] == pytest.approx(0.1, abs=1e-5)  # stopped half way through the turn
    assert np.all(np.abs(robot.positions() - loop.screws()) <= robot.resolution())


def test_a_link_lost_mid_turn_names_the_screw_whose_position_is_unknown(gantry, monkeypatch):
    from tunekit.hardware.errors import RobotConnectionError

    loop, bench = gantry
    send = bench.robot.grbl.command

    def drop_on_turn(line, *args, **kwargs):
        if " A" in line:
            loop.robot.faults.arm("drop_on_move")
        return send(line, *args, **kwargs)

    monkeypatch.setattr(bench.robot.grbl, "command", drop_on_turn)
    deltas = np.zeros(11)
    deltas[1] = 0.1
    with pytest.raises(RobotConnectionError, match=r"R2 was turning when the link failed: it stands somewhere between "
                                                   r"its counted \+0\.0000 and the move's end") as info:
        bench.move(deltas)
    assert bench.robot.positions()[1] == 0.0 and info.value.resumable is False


def test_ctrl_c_mid_turn_stops_the_gantry_and_counts_what_turned(gantry, monkeypatch):
    loop, bench = gantry
    robot = bench.robot
    send = robot.grbl.command

    def interrupted_turn(line, *args, **kwargs):
        if " A" not in line:
            return send(line, *args, **kwargs)
        loop.robot.rate = 100.0  # a 0.45 s turn
        send(line, *args, **kwargs)
        time.sleep(0.05)
        raise KeyboardInterrupt  # Ctrl-C while it turns

    monkeypatch.setattr(robot.grbl, "command", interrupted_turn)
    before = loop.screws()
    deltas = np.zeros(11)
    deltas[4] = 0.25
    with pytest.raises(KeyboardInterrupt):
        bench.move(deltas)
    turned = loop.screws()[4] - before[4]
    assert 0.01 < turned < 0.2
    assert not loop.robot._queue and loop.robot.state != "Run"
    assert np.all(np.abs(robot.positions() - loop.screws()) <= robot.resolution())


def test_the_loopback_gantry_turns_a_screw_only_when_engaged_and_crashes_when_dragged():
    with GantryGrblServer([[20.0, 20.0], [40.0, 20.0]], engage_mm=-10.0, lifetime_s=30) as server:
        client = SerialRobot(f"socket://127.0.0.1:{server.port}", axes=["X", "Y", "Z", "A"], units_per_screw=1.0, **FAST_ROBOT)
        client.connect()
        try:
            def run(line):
                client.command(line)
                return client.wait_idle(1.0, line)

            run("G91 G0 A90")  # up at Z 0: turns nothing
            run("G90 G0 X20 Y20")
            run("G90 G0 Z-10")
            run("G91 G0 A-45")
            run("G91 G0 A10")
            np.testing.assert_allclose(server.screw_angles(), [-35.0, 0.0])
            with pytest.raises(RobotAlarmError, match="ALARM:1"):
                run("G90 G0 X40")  # XY while engaged
            assert server.stats["crashes"] == 1
            np.testing.assert_allclose(server.machine_position()[:2], [20.0, 20.0])  # stopped where it began to drag
        finally:
            client.close()


def test_a_gantry_can_be_one_of_the_controllers():
    from tunekit.hardware.loopback import GrblServer
    from tunekit.hardware.multi_robot import MultiRobot

    with GrblServer(axes="XY", lifetime_s=30) as axes, GantryGrblServer([[20.0, 20.0], [40.0, 20.0]], lifetime_s=30) as head:
        robot = MultiRobot([serial(f"socket://127.0.0.1:{axes.port}", axes=["X", "Y"], screw_names=["R1", "R2"], **FAST_ROBOT),
                            {"kind": "gantry-robot", "url": f"socket://127.0.0.1:{head.port}", "screw_xy_mm": [[20, 20], [40, 20]],
                             "screw_names": ["C1", "C2"], **FAST_ROBOT}])
        robot.connect()
        try:
            assert robot.dead_reckoned
            robot.restore_positions(np.array([9.0, 9.0, 0.5, -0.5]))  # only the gantry's part is taken
            move = robot.move(np.array([0.1, -0.2, 0.25, 0.0]))
            np.testing.assert_allclose(move.positions, [0.1, -0.2, 0.75, -0.5], atol=1e-9)
            np.testing.assert_allclose(axes.machine_position() / 180, [0.1, -0.2])
            np.testing.assert_allclose(head.screw_angles() / 180, [0.25, 0.0])
        finally:
            robot.close()


# -- bench files ------------------------------------------------------------------------------------


def hardware(robot: dict) -> dict:
    return {"hardware": {"kind": "bench", "vna": {"kind": "scpi-vna", "resource": "TCPIP::10.0.0.2::5025::SOCKET"},
                         "robot": robot}}


def serial(url: str = "/dev/ttyUSB0", **params) -> dict:
    return {"kind": "serial-robot", "url": url, **params}


def test_a_robots_table_validates_with_each_controller(fresh_plugins):
    from tunekit.recipe import recipe_from_dict

    recipe = recipe_from_dict(hardware({"kind": "robots", "controllers": [
        serial("/dev/ttyUSB0", axes=["X", "Y", "Z", "A", "B", "C"], screw_names=["R1", "R2", "R3", "R4", "R5", "R6"]),
        serial("/dev/ttyUSB1", axes=["X", "Y"], screw_names=["M12", "M23"])]}))
    bench = recipe.build("hardware")
    assert bench.num_screws == 8 and bench.screw_names[-2:] == ["M12", "M23"]
    assert bench.robot.slices == [slice(0, 6), slice(6, 8)]


@pytest.mark.parametrize("robot, expected", [
    ({"kind": "robots", "controllers": [{"kind": "scpi-vna", "resource": "x"}]},
     r"robot\.controllers\.0\.kind: 'scpi-vna' is not a robot; robots installed: gantry-robot, serial-robot"),
    ({"kind": "robots", "controllers": [serial(), {"kind": "serial-robot", "urll": "x"}]},
     r"robot\.controllers\.1\.urll: unknown key; did you mean 'url'\?"),
    ({"kind": "robots", "controllers": [serial(axes=["X", "Y"]), serial("/dev/ttyUSB1", axes=["X", "Y"])]},
     r"robot\.controllers\.1\.screw_names: 'X' is already a screw of controllers\.0; screw names must be unique"),
    ({"kind": "robots", "controllers": [serial(screw_names=list("abcd")), serial(screw_names=list("efgh"))]},
     r"robot\.controllers\.1\.url: '/dev/ttyUSB0' is controllers\.0's too"),
    ({"kind": "robots", "controllers": [serial(), serial("/dev/ttyUSB1", axes=["X", "Q"], screw_names=["a", "b"])]},
     r"robot\.controllers\.1: serial-robot: axes \['X', 'Q'\] must be distinct letters"),
    ({"kind": "robots", "controllers": [{"kind": "robots", "controllers": [serial()]}]},
     r"robot\.controllers\.0\.kind: a controller cannot itself be 'robots'"),
    ({"kind": "robots", "controllers": []}, r"robot\.controllers: List should have at least 1 item"),
    ({"kind": "gantry-robot", "url": "x", "screw_xy_mm": [[0, 0], [10, 0]], "engage_mm": 5.0},
     r"gantry-robot: engage_mm \(5\) must be below clear_mm \(0\)"),
    ({"kind": "gantry-robot", "url": "x", "screw_xy_mm": [[0, 0]], "rotary_axis": "Z"},
     r"gantry-robot: rotary_axis 'Z' and lift_axis 'Z' must be two different axes"),
])
def test_bad_robot_tables_are_refused_naming_the_controller_and_key(fresh_plugins, robot, expected):
    from tunekit.recipe import recipe_from_dict

    with pytest.raises(RecipeError, match=expected):
        recipe_from_dict(hardware(robot))


def test_travel_and_resolution_are_each_controllers_in_screw_order():
    from tunekit.hardware.multi_robot import MultiRobot

    robot = MultiRobot([serial(axes=["X", "Y"], travel=(-360.0, 360.0)), serial("/dev/ttyUSB1", axes=["X"], screw_names=["R3"],
                                                                             units_per_screw=90.0)])
    low, high = robot.limits()
    np.testing.assert_array_equal(low, [-2.0, -2.0, -np.inf])
    np.testing.assert_array_equal(high, [2.0, 2.0, np.inf])
    np.testing.assert_allclose(robot.resolution(), [0.001 / 180, 0.001 / 180, 0.001 / 90])
    assert robot.screw_names == ["X", "Y", "R3"] and not robot.dead_reckoned


def test_a_robots_table_built_directly_raises_one_bench_config_error():
    from tunekit.hardware.multi_robot import MultiRobot

    with pytest.raises(BenchConfigError, match=r"^robots: controllers\.1\.url: required key is missing"):
        MultiRobot([serial(), {"kind": "serial-robot"}])


def test_bench_serve_serves_a_23_screw_unit_on_several_controllers_and_its_file_validates(tmp_path, fresh_plugins):
    path = tmp_path / "bench.toml"
    served = CliRunner().invoke(cli, ["bench", "serve", "--preset", "cavity-12", "--option", "coupling_screws=true",
                                      "--robot-layout", "controllers", "--lifetime", "3", "--write", str(path)])
    assert served.exit_code == 0, served.output
    assert served.output.count("socket://127.0.0.1:") >= 4 and "robot 4/4" in served.output
    checked = CliRunner().invoke(cli, ["validate", str(path)])
    assert checked.exit_code == 0, checked.output
    from tunekit.recipe import load_recipe

    robot = load_recipe(path).component("hardware").params.robot
    assert robot["kind"] == "robots" and sum(len(c["axes"]) for c in robot["controllers"]) == 23
