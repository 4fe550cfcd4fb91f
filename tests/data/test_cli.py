"""``tunekit dataset`` and ``tunekit surrogate``: the commands over the data API, and their exit codes."""

import json

import pytest
from click.testing import CliRunner

from tunekit.cli import cli
from tunekit.data.dataset import read_dataset

RECIPE = """seed = 3
[filter]
kind = "coupling-matrix"
preset = "easy-2"
num_points = 41
"""


@pytest.fixture
def run(fresh_plugins):
    def _run(*args):
        return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)

    return _run


def test_sample_resume_and_info(run, write, tmp_path):
    recipe = write("easy.toml", RECIPE)
    out = tmp_path / "pairs.h5"
    first = run("dataset", "sample", recipe, "--pairs", 40, "--chunk", 16, "--out", out)
    assert first.exit_code == 0, first.output
    assert "40 pairs (40 added" in first.output
    second = run("dataset", "sample", recipe, "--pairs", 60, "--chunk", 16, "--out", out)
    assert "60 pairs (20 added" in second.output and read_dataset(out).num_pairs == 60
    info = run("dataset", "info", out, "--json")
    summary = json.loads(info.output)
    assert summary["pairs"] == 60 and summary["source"] == "sample" and [s["name"] for s in summary["screws"]] == ["R1", "R2"]
    assert "pairs meeting the spec" in summary
    assert run("dataset", "info", out).exit_code == 0


def test_sample_with_an_override_that_does_not_exist_is_exit_2(run, write, tmp_path):
    result = run("dataset", "sample", write("easy.toml", RECIPE), "filter.colour=red", "--pairs", 5, "--out", tmp_path / "x.h5")
    assert result.exit_code == 2 and "filter.colour" in result.output
    assert not (tmp_path / "x.h5").exists()


def test_import_csv_refuses_to_overwrite_and_reports_bad_rows(run, tmp_path):
    (tmp_path / "p.csv").write_text("a,S11_re@1,S11_re@2,S11_im@1,S11_im@2\n0,0.1,0.2,0,0\n1,0.3,0.4,0,0\n")
    ok = run("dataset", "import", tmp_path / "p.csv", "--out", tmp_path / "p.h5", "--passband-mhz", "1,2")
    assert ok.exit_code == 0, ok.output
    assert read_dataset(tmp_path / "p.h5").spec.return_loss_db == 20.0
    again = run("dataset", "import", tmp_path / "p.csv", "--out", tmp_path / "p.h5")
    assert again.exit_code == 2 and "--force" in again.output
    (tmp_path / "bad.csv").write_text("a,S11_re@1,S11_re@2,S11_im@1,S11_im@2\n0,0.1,0.2,0,0\n1,0.3,oops,0,0\n")
    bad = run("dataset", "import", tmp_path / "bad.csv", "--out", tmp_path / "bad.h5")
    assert bad.exit_code == 2 and "line 3" in bad.output and "oops" in bad.output
    assert not (tmp_path / "bad.h5").exists()


def test_surrogate_fit_and_info(run, write, tmp_path):
    recipe = write("easy.toml", RECIPE)
    run("dataset", "sample", recipe, "--pairs", 60, "--out", tmp_path / "pairs.h5")
    fit = run("surrogate", "fit", tmp_path / "pairs.h5", "--out", tmp_path / "m.pt", "--hidden", "16", "--epochs", 5,
              "--threads", 1)
    assert fit.exit_code == 0, fit.output
    assert "S11 error, dB (mean / p95 / worst)" in fit.output
    assert (tmp_path / "m.pt").exists() and (tmp_path / "m.png").exists()
    info = run("surrogate", "info", tmp_path / "m.pt")
    assert info.exit_code == 0 and "R1, R2" in info.output
    missing = run("surrogate", "fit", tmp_path / "none.h5", "--out", tmp_path / "n.pt")
    assert missing.exit_code == 2 and "does not exist" in missing.output
