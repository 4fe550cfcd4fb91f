"""A production run: unit after unit with one policy, a record per unit, a batch report, resumable."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from tunekit.errors import TunekitError
from tunekit.hardware.errors import VnaInstrumentError

from .conftest import FAST_ROBOT, FAST_VNA


@pytest.fixture
def run_dir(make_run):
    return make_run("demo", {
        "filter": {"kind": "coupling-matrix", "preset": "easy-2", "dtype": "float64"},
        "observation": {"kind": "s11-db"},
        "agent": {"kind": "coordinate-search", "objective": "worst"},
        "env": {"max_steps": 60},
    })


@pytest.fixture
def bench_file(loop, tmp_path):
    import tomli_w

    table = loop.bench_table(vna=FAST_VNA, robot=FAST_ROBOT, fsync=False)
    for key in ("passband_mhz", "return_loss_db"):
        table.pop(key)
    path = tmp_path / "bench.toml"
    path.write_text(tomli_w.dumps({"hardware": table}))
    return path


def test_mounting_a_serial_puts_another_unit_on_the_loopback(loop):
    from tunekit.hardware.handler import HandlerClient

    handler = HandlerClient(loop.handler_url())
    assert handler.current() is None
    seeds = {serial: int(handler.mount(serial).split("=")[1]) for serial in ("A1", "A2")}
    assert seeds["A1"] != seeds["A2"] and handler.current() == "A2"
    assert loop.unit.unit_seed == seeds["A2"] == loop.unit_seed_of("A2")
    np.testing.assert_allclose(loop.screws(), loop.start_positions)  # the robot stands where the new unit's screws are
    before = loop.screws()
    assert int(handler.mount("A1").split("=")[1]) == seeds["A1"]  # the same serial is the same unit
    assert not np.allclose(loop.screws(), before)
    with pytest.raises(TunekitError, match="refused 'MOUNT bad serial'"):
        handler._request("MOUNT bad serial")


def test_a_production_run_tunes_different_units_one_after_the_other(run_dir, bench_file, loop, tmp_path):
    from tunekit.hardware.handler import HandlerClient
    from tunekit.hardware.journal import read_journal
    from tunekit.procedures.production import production, read_production

    out = tmp_path / "batch"
    result = production(run_dir, bench_file, units=3, handler=HandlerClient(loop.handler_url()), out=out, live=False)
    assert result.status == "completed" and [u.serial for u in result.units] == ["UNIT-0001", "UNIT-0002", "UNIT-0003"]
    info = read_production(out)
    assert info.status == "completed" and info.units_done == 3 and info.units_passed == result.passed
    starts = []
    for u in result.units:
        record = json.loads((out / "units" / u.serial / "unit.json").read_text())
        report = json.loads((out / u.apply / "report.json").read_text())
        assert record["passed"] == report["passed"] and record["steps"] == report["steps"]
        assert record["worst_return_loss_db"] == report["verification"]["worst_return_loss_db"]
        assert record["moves"] == sum(row["moves"] for row in report["history"]) >= record["steps"]
        assert (out / u.touchstone).exists() and read_journal(out / u.journal)
        starts.append(report["start_positions"])
    assert len({tuple(np.round(s, 6)) for s in starts}) == 3  # three units, each where it came off the line
    html = (out / "report.html").read_text()
    assert f"{result.passed} of 3" in html and html.count("<tr class=") == 3 and "<svg" in html
    assert "<script" not in html  # opens offline, fetches nothing


def test_a_batch_stopped_by_a_fault_resumes_where_it_stopped(run_dir, bench_file, loop, tmp_path):
    from tunekit.hardware.handler import HandlerClient
    from tunekit.procedures.production import production, read_production

    class FaultOnS2(HandlerClient):
        """The loopback's handler; the VNA reports an error at the first sweep of unit S2."""

        def mount(self, serial):
            detail = super().mount(serial)
            if serial == "S2":
                loop.vna.faults.arm("sweep_error")
            return detail

    out = tmp_path / "batch"
    handler = FaultOnS2(loop.handler_url())
    with pytest.raises(VnaInstrumentError):
        production(run_dir, bench_file, serials=["S1", "S2", "S3"], handler=handler, out=out, live=False)
    info = read_production(out)
    assert info.status == "fault" and info.units_done == 1 and info.serials == ["S1", "S2"]
    kept = (out / "units" / "S1" / "unit.json").read_text()
    assert json.loads((out / "units" / "S2" / "apply" / "report.json").read_text())["status"] == "fault"
    result = production(run_dir, bench_file, handler=handler, out=out, resume=True, live=False)
    assert result.status == "completed" and [u.serial for u in result.units] == ["S1", "S2", "S3"]
    assert (out / "units" / "S1" / "unit.json").read_text() == kept  # a finished unit is not tuned again
    report = json.loads((out / "units" / "S2" / "apply" / "report.json").read_text())
    assert report["sessions"] == 2 and report["status"] == "tuned"  # S2 resumed its own apply
    assert result.units[1].apply == "units/S2/apply" and read_production(out).sessions == 2


def test_serials_are_checked_before_anything_moves(run_dir, bench_file, loop, tmp_path):
    from tunekit.hardware.handler import HandlerClient
    from tunekit.procedures.production import production

    handler = HandlerClient(loop.handler_url())
    lines = len(loop.robot.lines)
    with pytest.raises(TunekitError, match="A1 given more than once"):
        production(run_dir, bench_file, serials=["A1", "A1"], handler=handler, out=tmp_path / "a")
    with pytest.raises(TunekitError, match="serial = '../x' is not a valid name"):
        production(run_dir, bench_file, serials=["../x"], handler=handler, out=tmp_path / "b")
    assert len(loop.robot.lines) == lines and loop.serial is None


def test_the_apply_command_runs_a_batch_through_the_handler_or_the_operator(run_dir, bench_file, loop, tmp_path):
    from tunekit.cli import cli

    out = tmp_path / "cli-batch"
    result = CliRunner().invoke(cli, ["apply", str(run_dir), "--bench", str(bench_file), "--serials", "B1,B2",
                                      "--handler", loop.handler_url(), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "of 2 units passed" in result.output and (out / "report.html").exists()
    # no handler: the operator is asked for each serial and to swap each unit
    out = tmp_path / "operator"
    result = CliRunner().invoke(cli, ["apply", str(run_dir), "--bench", str(bench_file), "--serial-prompt", "--out",
                                      str(out)], input="C7\n\n\n")
    assert result.exit_code == 0, result.output
    assert "serial of the next unit" in result.output and "put unit C7 on the bench" in result.output
    assert json.loads((out / "production.json").read_text())["serials"] == ["C7"]
