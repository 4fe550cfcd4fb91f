"""Bench run files read back typed: the journal, apply's report.json, and where apply writes."""

import errno
import json
import os

import pytest

from tunekit.errors import TunekitError, WriteError
from tunekit.hardware.journal import JOURNAL_FILE, Journal, JournalError, read_journal
from tunekit.records import RecordError
from tunekit.safety import UnsafeFileError


def _journal(tmp_path, *lines: str):
    folder = tmp_path / "journal"
    folder.mkdir()
    (folder / JOURNAL_FILE).write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return folder


GOOD = json.dumps({"seq": 1, "type": "measure", "positions": [0.1, -0.2], "touchstone": "touchstone/000001.s2p",
                   "points": 3, "future_key": {"kept": True}})


# -- the journal --------------------------------------------------------------------------------------


def test_a_journal_record_reads_back_as_written_unknown_keys_kept(tmp_path):
    records = read_journal(_journal(tmp_path, GOOD))
    assert records == [json.loads(GOOD)]


def test_a_record_of_a_type_the_journal_never_writes_is_refused_naming_file_line_and_key(tmp_path):
    folder = _journal(tmp_path, GOOD, json.dumps({"seq": 2, "type": "teleport"}), GOOD)
    with pytest.raises(RecordError, match=r"line 2 of journal .*journal\.jsonl.*type = 'teleport' must be one of") as exc:
        read_journal(folder)
    assert exc.value.exit_code == 2


def test_a_record_without_a_type_is_refused(tmp_path):
    with pytest.raises(RecordError, match=r"line 1 of journal .*type is missing"):
        read_journal(_journal(tmp_path, json.dumps({"seq": 1}), GOOD))


@pytest.mark.parametrize("key, value, says", [
    ("positions", [0.1, "0.2"], "positions.1 = '0.2' must be a number"),
    ("before", [0.1, float("nan")], "before.1 = nan must be a finite number"),
    ("after", [float("inf")], "after.0 = inf must be a finite number"),
    ("target", 0.5, "target = 0.5 must be a list"),
    ("positions", [True, 0.0], "positions.0 = True must be a number"),
])
def test_positions_must_be_lists_of_finite_numbers(tmp_path, key, value, says):
    line = json.dumps({"seq": 1, "type": "moving", "before": [0.0], "target": [0.1], key: value})
    with pytest.raises(RecordError, match="line 1 of journal") as exc:
        read_journal(_journal(tmp_path, line, GOOD))
    assert says in str(exc.value)


def test_a_record_that_is_no_object_is_refused(tmp_path):
    with pytest.raises(RecordError, match=r"line 1 of journal .* holds a list"):
        read_journal(_journal(tmp_path, "[1, 2]", GOOD))


def test_a_last_line_cut_short_by_a_crash_is_skipped(tmp_path):
    folder = _journal(tmp_path, GOOD)
    with open(folder / JOURNAL_FILE, "a", encoding="utf-8") as handle:
        handle.write(GOOD[:20])  # no newline: the write a crash interrupted
    assert read_journal(folder) == [json.loads(GOOD)]


def test_a_damaged_line_before_the_last_is_still_an_error(tmp_path):
    with pytest.raises(JournalError, match="line 1 is not valid JSON"):
        read_journal(_journal(tmp_path, GOOD[:20], GOOD))


def test_a_line_longer_than_the_limit_is_refused_without_reading_it_whole(tmp_path, monkeypatch):
    import tunekit.hardware.journal as journal

    monkeypatch.setattr(journal, "MAX_LINE_CHARS", 200)
    long = json.dumps({"seq": 1, "type": "note", "text": "x" * 400})
    with pytest.raises(RecordError, match=r"line 2 is longer than 200 characters.*MAX_LINE_CHARS"):
        read_journal(_journal(tmp_path, GOOD, long))


@pytest.mark.parametrize("name", ["../../outside.s2p", "/etc/passwd", "touchstone/../../x.s2p"])
def test_a_touchstone_name_outside_the_journal_folder_is_refused_with_the_name(tmp_path, name):
    line = json.dumps({"seq": 1, "type": "measure", "positions": [0.0], "touchstone": name})
    with pytest.raises(UnsafeFileError, match="line 1: touchstone") as exc:
        read_journal(_journal(tmp_path, line))
    assert repr(name) in str(exc.value) and exc.value.exit_code == 2


def test_a_touchstone_link_out_of_the_journal_folder_is_refused(tmp_path):
    folder = _journal(tmp_path, json.dumps({"seq": 1, "type": "measure", "touchstone": "touchstone/000001.s2p"}))
    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", folder / "touchstone")
    with pytest.raises(UnsafeFileError, match="points outside"):
        read_journal(folder)


def test_a_journal_continues_typed_records(tmp_path):
    journal = Journal(tmp_path / "journal", fsync=True)
    journal.record("note", text="one", positions=[0.5])
    journal.close()
    again = Journal(tmp_path / "journal", fsync=False)
    assert again.resumed and again.record("stop", reason="interrupt")["seq"] == 2
    again.close()
    assert [r["type"] for r in read_journal(tmp_path / "journal")] == ["note", "stop"]


def test_a_full_disk_while_journaling_is_a_write_error_with_the_path(tmp_path, monkeypatch):
    journal = Journal(tmp_path / "journal", fsync=True)

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(WriteError, match=r"cannot write .*journal\.jsonl.*No space left on device.*free") as exc:
        journal.record("note", text="x")
    assert exc.value.exit_code == 1
    journal.close()


# -- apply's report.json ------------------------------------------------------------------------------


def _report(tmp_path, **fields):
    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    report = {"steps": 3, "status": "fault", "history": [{"step": 1}], "sessions": 1, "seconds": 2.5,
              "dry_run": False, "future": 1, **fields}
    (out / "report.json").write_text(json.dumps(report))
    return out


def test_a_report_to_resume_reads_back_typed_unknown_keys_kept(tmp_path):
    from tunekit.procedures.apply import ApplyReport, _previous_report

    previous = _previous_report(_report(tmp_path), resume=True)
    assert isinstance(previous, ApplyReport)
    assert (previous.steps, previous.sessions, previous.seconds, previous.status) == (3, 1, 2.5, "fault")
    assert previous.model_extra == {"future": 1}


@pytest.mark.parametrize("fields, says", [
    ({"steps": "3"}, "steps = '3' must be an integer"),
    ({"steps": -1}, "steps = -1 must be >= 0"),
    ({"history": {"step": 1}}, "history = {'step': 1} must be a list"),
    ({"history": [1, 2]}, "history.0 = 1 must be an object"),
    ({"status": "exploded"}, "status = 'exploded' must be one of"),
    ({"status": None}, "status = None must be one of"),
    ({"sessions": 1.5}, "sessions = 1.5 must be an integer"),
    ({"seconds": -2.0}, "seconds = -2.0 must be a finite number of seconds >= 0"),
    ({"seconds": float("inf")}, "seconds = inf must be a finite number of seconds >= 0"),
])
def test_a_report_apply_never_writes_is_refused_naming_the_file_and_key(tmp_path, fields, says):
    from tunekit.procedures.apply import _previous_report

    out = _report(tmp_path, **fields)
    with pytest.raises(RecordError) as exc:
        _previous_report(out, resume=True)
    assert str(out / "report.json") in str(exc.value) and says in str(exc.value)
    assert exc.value.exit_code == 2


@pytest.mark.parametrize("missing", ["steps", "status"])
def test_a_report_without_steps_or_status_is_refused(tmp_path, missing):
    from tunekit.procedures.apply import _previous_report

    out = _report(tmp_path)
    data = json.loads((out / "report.json").read_text())
    del data[missing]
    (out / "report.json").write_text(json.dumps(data))
    with pytest.raises(RecordError, match=f"{missing} is missing"):
        _previous_report(out, resume=True)


def test_a_report_that_is_no_json_object_is_refused(tmp_path):
    from tunekit.procedures.apply import _previous_report

    out = _report(tmp_path)
    (out / "report.json").write_text("[]")
    with pytest.raises(RecordError, match="holds a list"):
        _previous_report(out, resume=True)
    (out / "report.json").write_text("{not json")
    with pytest.raises(RecordError, match="is not valid JSON"):
        _previous_report(out, resume=True)


def test_a_tuned_report_has_nothing_to_resume(tmp_path):
    from tunekit.procedures.apply import _previous_report

    with pytest.raises(TunekitError, match="already tuned \\(3 steps\\)"):
        _previous_report(_report(tmp_path, status="tuned"), resume=True)


def _full_report():
    return {"status": "running", "run": "r", "agent": "a", "checkpoint": None, "bench": "b", "dry_run": False,
            "spec": {"return_loss_db": 20.0, "passband_mhz": [740.0, 760.0]}, "steps": 1, "budget": 5,
            "seconds": 0.1, "sessions": 1, "history": [{"step": 1, "margin_db": None, "applied": [0.1, None]}]}


def test_the_report_is_written_atomically_and_reads_back(tmp_path):
    from tunekit.procedures.apply import _previous_report, _write_report

    _write_report(tmp_path, _full_report())
    assert _previous_report(tmp_path, resume=True).steps == 1
    assert "| 1 | n/a | +0.100 n/a |" in (tmp_path / "report.md").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json", "report.md"]  # no temporary file left


def test_a_full_disk_writing_the_report_is_a_write_error_and_leaves_the_old_report_whole(tmp_path, monkeypatch):
    from tunekit.procedures.apply import _write_report

    _write_report(tmp_path, _full_report())
    before = (tmp_path / "report.json").read_text()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(WriteError, match=r"cannot write .*report\.json.*No space left on device.*free on its file system") as exc:
        _write_report(tmp_path, {**_full_report(), "steps": 2})
    assert exc.value.exit_code == 1 and exc.value.path == str(tmp_path / "report.json")
    assert (tmp_path / "report.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json", "report.md"]


# -- where apply writes --------------------------------------------------------------------------------


def test_the_default_output_folder_is_refused_when_apply_is_a_link(make_run, tmp_path):
    from tunekit.procedures.apply import apply

    run = make_run("linked", {"filter": {"kind": "coupling-matrix", "preset": "easy-2", "dtype": "float64"},
                              "observation": {"kind": "s11-db"},
                              "agent": {"kind": "coordinate-search", "objective": "worst"}})
    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", run / "apply")
    with pytest.raises(UnsafeFileError, match=r"apply output folder .*apply.* is a symbolic link"):
        apply(run, tmp_path / "no-bench.toml")
    assert list((tmp_path / "elsewhere").iterdir()) == []


def test_resume_from_a_damaged_report_is_a_clean_exit_2_naming_the_file_and_key(make_run, tmp_path):
    from click.testing import CliRunner

    from tunekit.cli import cli

    run = make_run("resumed", {"filter": {"kind": "coupling-matrix", "preset": "easy-2", "dtype": "float64"},
                               "observation": {"kind": "s11-db"},
                               "agent": {"kind": "coordinate-search", "objective": "worst"}})
    out = _report(tmp_path, history="lost")
    result = CliRunner().invoke(cli, ["apply", str(run), "--bench", str(tmp_path / "bench.toml"), "--out", str(out),
                                      "--resume"])
    assert result.exit_code == 2, result.output
    assert "report.json" in result.output and "history = 'lost' must be a list" in result.output
    assert "Traceback" not in result.output


from .test_apply import bench_file, loop, run_dir  # noqa: E402,F401  (the loopback apply fixtures)


def test_a_disk_that_fills_during_apply_is_a_write_error_and_the_output_folder_resumes(run_dir, bench_file, tmp_path,  # noqa: F811
                                                                                       monkeypatch):
    import tunekit.procedures.apply as applying
    from tunekit.writing import write_error

    out = tmp_path / "applied"
    real, calls = applying.write_json_atomic, []

    def fills_at_the_third(path, data):
        calls.append(path)
        if len(calls) >= 3:  # the report before the first move, after step 1, then the disk is full
            raise write_error(OSError(errno.ENOSPC, "No space left on device"), path)
        real(path, data)

    monkeypatch.setattr(applying, "write_json_atomic", fills_at_the_third)
    with pytest.raises(WriteError, match="report.json.*No space left on device") as exc:
        applying.apply(run_dir, bench_file, out=out)
    assert exc.value.exit_code == 1
    left = json.loads((out / "report.json").read_text())
    assert left["status"] == "running" and left["steps"] == 1 and "--resume" in left["resume"]
    monkeypatch.setattr(applying, "write_json_atomic", real)
    result = applying.apply(run_dir, bench_file, out=out, resume=True)  # the bench was closed: it connects again
    assert result.status == "tuned" and result.report["sessions"] == 2 and result.steps >= 1
