"""A full disk ends a run, a resume or an import in one clear message (exit 1, the path and the free space);
the run folder stays resumable, a data set is never left half written, and nothing crashes.

The ``small_disk`` tests fill a real 4 MiB tmpfs (skipped where it cannot be mounted); the ``injected``
ones raise ``ENOSPC`` where tunekit writes its files, and run everywhere.
"""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tunekit.cli import cli
from tunekit.errors import WriteError
from tunekit.runfolder import RunFolder

ROOT = Path(__file__).resolve().parents[1]

RECIPE = """name = "small"
seed = 3
[filter]
kind = "coupling-matrix"
preset = "easy-2"
[observation]
kind = "pca"
n_components = 4
num_samples = 40
[agent]
kind = "td3"
hidden_dims = [8]
buffer_size = 200
batch_size = 8
learning_starts = 8
[env]
num_envs = 2
max_steps = 5
[train]
env_steps = 40
eval_every_episodes = 2
eval_episodes = 1
checkpoint_every_episodes = 2
[eval]
episodes = 2
num_envs = 2
"""


def _command(*argv):
    return CliRunner().invoke(cli, [str(a) for a in argv], catch_exceptions=False)


def _said(result) -> str:
    return " ".join(result.output.split())


def _fill_after_first_checkpoint(monkeypatch, fill):
    """Call ``fill()`` once the run has saved its first checkpoint (the disk fills up mid-run)."""
    save = RunFolder.save_checkpoint

    def save_then_fill(self, state, tag):
        path = save(self, state, tag)
        fill()
        monkeypatch.setattr(RunFolder, "save_checkpoint", save)
        return path

    monkeypatch.setattr(RunFolder, "save_checkpoint", save_then_fill)


def _clean_end(run: Path) -> None:
    """What a run stopped by a full disk leaves: run.json parses, its checkpoint loads, no temporary files."""
    info = RunFolder.open(run).read_info()
    assert info.status in ("failed", "running")  # running: run.json itself could not be written, the pid is gone
    assert (run / "checkpoints" / "LATEST").read_text().strip() == "last.pt"
    assert not [p for p in run.rglob(".*tmp*")], "a temporary file was left behind"


def test_a_run_whose_disk_fills_up_ends_in_one_message_and_resumes_once_there_is_room(small_disk, tmp_path, monkeypatch):
    (tmp_path / "r.toml").write_text(RECIPE)
    run = small_disk.path / "run"
    _fill_after_first_checkpoint(monkeypatch, small_disk.fill)
    result = _command("run", tmp_path / "r.toml", "--out", run)
    said = _said(result)
    assert result.exit_code == 1, result.output
    assert f"cannot write '{run}" in said and "No space left on device" in said and "free on its file system" in said
    assert f"tunekit run --resume {run}" in said and "Traceback" not in result.output
    _clean_end(run)
    small_disk.release()
    again = _command("run", "--resume", run)
    assert again.exit_code == 0, again.output
    assert RunFolder.open(run).read_info().status == "completed" and RunFolder.open(run).read_summary().eval


def test_a_resume_on_a_full_disk_changes_nothing_and_works_once_there_is_room(small_disk, tmp_path, monkeypatch):
    (tmp_path / "r.toml").write_text(RECIPE)
    run = small_disk.path / "run"
    _fill_after_first_checkpoint(monkeypatch, small_disk.fill)
    assert _command("run", tmp_path / "r.toml", "--out", run).exit_code == 1
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    small_disk.fill()  # whatever the first run freed on its way out
    result = _command("run", "--resume", run)
    said = _said(result)
    assert result.exit_code == 1, result.output
    assert "cannot write" in said and "run.json" in said and "Nothing was changed in the run folder" in said
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    small_disk.release()
    assert _command("run", "--resume", run).exit_code == 0


def _big_csv(path: Path, pairs: int = 400, points: int = 400) -> None:
    rng = np.random.default_rng(0)
    grid = np.linspace(700.0, 760.0, points)
    with open(path, "w") as handle:
        handle.write(",".join(["a", "b", *(f"S11_re@{f:.4f}" for f in grid), *(f"S11_im@{f:.4f}" for f in grid)]) + "\n")
        for k in range(pairs):
            values = [k * 0.01, -k * 0.01, *rng.uniform(-0.5, 0.5, 2 * points)]
            handle.write(",".join(f"{v:.6f}" for v in values) + "\n")


@pytest.mark.parametrize("checked_first", [True, False], ids=["free space checked first", "disk fills while writing"])
def test_a_data_set_import_onto_a_full_disk_fails_cleanly_and_leaves_no_file(small_disk, tmp_path, checked_first):
    _big_csv(tmp_path / "big.csv")  # about 2.5 MiB as HDF5
    small_disk.fill(leave=1 << 20)
    out = small_disk.path / "out.h5"
    patch = "" if checked_first else "import tunekit.data.dataset as d; d.check_free_space = lambda *a, **k: None; "
    code = patch + f"from tunekit.cli import main; raise SystemExit(main(['dataset', 'import', {str(tmp_path / 'big.csv')!r}, '--out', {str(out)!r}]))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "TUNEKIT_DISABLE_PLUGIN_AUTOLOAD": "1"})
    said = " ".join(done.stderr.split())
    assert done.returncode == 1, (done.returncode, done.stderr[-2000:])  # -11 was a segfault inside h5py
    assert f"cannot write data set '{out}'" in said or f"cannot write '{out}'" in said, said
    assert "free" in said and "Traceback" not in done.stderr and "Exception ignored" not in done.stderr
    assert sorted(p.name for p in small_disk.path.iterdir()) == [".filler"]


# -- the same, with ENOSPC injected where tunekit writes (runs without mount privileges) ----------------


@pytest.fixture
def injected(monkeypatch):
    """``arm()`` makes every fsync of an atomic write (run.json, checkpoints, summary) fail with ENOSPC."""
    import tunekit.writing as writing

    state = {"armed": False}
    real = os.fsync

    def fsync(fd):
        if state["armed"]:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(writing.os, "fsync", fsync)
    return lambda on=True: state.__setitem__("armed", on)


def test_injected_a_run_whose_writes_fail_ends_in_one_message_and_resumes(injected, tmp_path, monkeypatch):
    (tmp_path / "r.toml").write_text(RECIPE)
    run = tmp_path / "run"
    _fill_after_first_checkpoint(monkeypatch, injected)
    result = _command("run", tmp_path / "r.toml", "--out", run)
    said = _said(result)
    assert result.exit_code == 1 and "No space left on device" in said and "free on its file system" in said, said
    assert f"tunekit run --resume {run}" in said
    _clean_end(run)
    injected(False)
    assert _command("run", "--resume", run).exit_code == 0
    assert json.loads((run / "run.json").read_text())["status"] == "completed"


def test_injected_a_failed_atomic_write_keeps_the_old_file_and_removes_its_temporary(injected, tmp_path):
    from tunekit.writing import write_json_atomic

    write_json_atomic(tmp_path / "a.json", {"old": 1})
    injected()
    with pytest.raises(WriteError, match=r"cannot write '.*a\.json': No space left on device; .* free on its file system"):
        write_json_atomic(tmp_path / "a.json", {"new": 2})
    assert json.loads((tmp_path / "a.json").read_text()) == {"old": 1} and [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_a_write_error_is_a_run_failure_not_an_input_error():
    assert WriteError("x").exit_code == 1
