"""tunekit view PATH: what it opens, and one clear error for what it cannot (naming the file and line)."""

import json

import pytest
from click.testing import CliRunner

from tunekit.view.sources import ViewError, open_source
from tunekit.view.live import FolderView
from tunekit.errors import TunekitError


@pytest.fixture
def applied(run_dir, bench_file, tmp_path):
    from tunekit.procedures.apply import apply

    result = apply(run_dir, bench_file, out=tmp_path / "applied", live=False)
    return result


def events_of(path):
    return open_source(path).poll()


def test_an_apply_folder_opens_as_its_steps_and_sweeps(applied):
    view = FolderView(applied.folder, port=0)
    feed = view.feed
    assert feed.steps["step"] == list(range(1, applied.steps + 1))
    assert feed.sweep_count == applied.steps + 2 and feed.status["state"] == applied.status
    assert feed.meta["spec"]["passband_mhz"] == applied.report["spec"]["passband_mhz"]
    first = feed.sweep(0)  # read from its Touchstone file when asked
    assert first["trace"]["worst"]["db"] == pytest.approx(-applied.report["history"][0]["worst_return_loss_db"], abs=1.0)
    assert first["step"] == 0


def test_a_journal_is_followed_while_it_is_written(applied, tmp_path):
    """A line being written (no newline yet) waits for the next read; nothing is read twice."""
    journal = applied.folder / "journal" / "journal.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    copy = tmp_path / "growing"
    (copy / "touchstone").mkdir(parents=True)
    for f in (applied.folder / "journal" / "touchstone").iterdir():
        (copy / "touchstone" / f.name).write_bytes(f.read_bytes())
    half = len(lines) // 2
    (copy / "journal.jsonl").write_text("".join(lines[:half]) + lines[half][:10])
    source = open_source(copy)
    first = source.poll()
    with open(copy / "journal.jsonl", "a") as handle:
        handle.write(lines[half][10:] + "".join(lines[half + 1:]))
    second = source.poll()
    measures = sum(json.loads(l)["type"] == "measure" for l in lines)
    assert sum(k == "journal.sweep" for k, _ in first + second) == measures
    assert source.poll() == []


def test_a_damaged_journal_line_is_named(applied, tmp_path):
    journal = applied.folder / "journal" / "journal.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    lines[3] = "{this is not json\n"
    journal.write_text("".join(lines))
    with pytest.raises(ViewError, match=r"journal\.jsonl' line 4 is not valid JSON"):
        FolderView(applied.folder, port=0)


def test_a_journal_of_an_unknown_version_is_refused_by_name(applied):
    journal = applied.folder / "journal" / "journal.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    session = json.loads(lines[0])
    session["format_version"] = 99
    lines[0] = json.dumps(session) + "\n"
    journal.write_text("".join(lines))
    with pytest.raises(ViewError, match="line 1: format 'tunekit-bench-journal' version 99; this tunekit reads"):
        events_of(applied.folder)


def test_a_report_that_is_not_what_apply_writes_is_named(applied):
    report = applied.folder / "report.json"
    data = json.loads(report.read_text())
    data["status"] = "exploded"
    report.write_text(json.dumps(data))
    with pytest.raises(TunekitError, match=r"apply report .*report\.json.*status"):
        events_of(applied.folder)


def test_a_folder_of_something_else_says_what_it_looked_for(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ViewError, match="holds none of what tunekit view opens: a run folder"):
        open_source(tmp_path)
    with pytest.raises(ViewError, match="does not exist"):
        open_source(tmp_path / "missing")


def test_the_view_command_reports_bad_input_in_one_paragraph_and_exit_2(applied):
    from tunekit.cli import cli

    (applied.folder / "journal" / "journal.jsonl").write_text("garbage\n{}\n")
    result = CliRunner().invoke(cli, ["view", str(applied.folder), "--port", "0"])
    assert result.exit_code == 2
    assert "error:" in result.output and "line 1 is not valid JSON" in result.output


def test_a_run_folder_opens_as_its_training_curves(fresh_plugins, tmp_path):
    from tests.experiment.conftest import tiny
    from tunekit.experiment.runner import run

    result = run(tiny(**{"train.env_steps": 120}), out=tmp_path / "run")
    view = FolderView(result.folder.path, port=0)
    rows = result.folder.read_metrics()
    assert view.feed.episodes["episode"] == [r["episode"] for r in rows if r["type"] == "episode"]
    assert view.feed.tests["success_rate"] == [r["success_rate"] for r in rows if r["type"] == "test"]
    with open(result.folder.path / "metrics.jsonl", "a") as handle:
        handle.write('["a list, not a row"]\n')
    with pytest.raises(ViewError, match="line .* holds no row tunekit writes"):
        view.source.poll()
