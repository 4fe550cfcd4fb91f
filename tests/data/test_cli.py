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


# -- physically implausible data: exit 2, a message naming the file and the value, no traceback --------

GOOD_CSV_HEADER = "a,S11_re@730,S11_re@740,S11_im@730,S11_im@740\n"


def _s1p(rows: str, unit: str = "MHz", parameters: str = "a=1") -> str:
    return f"! Parameters = {{{parameters}}}\n# {unit} S RI R 50\n{rows}"


def _s2p(rows: str) -> str:
    return "! Parameters = {a=1}\n# MHz S RI R 50\n" + rows


IMPLAUSIBLE = {
    # name: (CSV text, or {file: text} of a Touchstone folder; what the message must say)
    "CSV frequency that overflows to inf in MHz": (
        "a,S11_re@0.73GHz,S11_re@1e308GHz,S11_im@0.73GHz,S11_im@1e308GHz\n0,0.1,0.2,0,0\n1,0.3,0.4,0,0\n",
        ["column 'S11_re@1e308GHz' is inf MHz, not a finite frequency", "strictly increasing"]),
    "CSV negative frequency": (
        "a,S11_re@-5,S11_re@740,S11_im@-5,S11_im@740\n0,0.1,0.2,0,0\n1,0.3,0.4,0,0\n",
        ["column 'S11_re@-5' is -5 MHz, not a positive frequency"]),
    "CSV frequencies that fall": (
        "a,S11_re@740,S11_re@730,S11_im@740,S11_im@730\n0,0.1,0.2,0,0\n1,0.3,0.4,0,0\n",
        ["column 'S11_re@730' (730 MHz) does not exceed column 'S11_re@740' before it (740 MHz)"]),
    "CSV |S11| above 1": (
        GOOD_CSV_HEADER + "0,0.1,0.2,0,0\n1,0.3,1.2,0,0.1\n",
        ["line 3 ('S11_re@740' = '1.2', 'S11_im@740' = '0.1')", "|S11| = 1.20416 at 740 MHz exceeds 1.001", "passive"]),
    "CSV dB value that overflows to inf": (
        "a,S11_dB@730,S11_dB@740\n0,-20,1e308\n1,-10,-3\n",
        ["line 2 ('S11_dB@740' = '1e308'): S11 at 740 MHz is not a finite number"]),
    "CSV |S21| above 1": (
        "a,S11_re@730,S11_re@740,S11_im@730,S11_im@740,S21_re@730,S21_re@740,S21_im@730,S21_im@740\n"
        "0,0.1,0.2,0,0,0.9,0.9,0,0\n1,0.3,0.2,0,0,0.9,0.9,0.9,0\n",
        ["line 3", "'S21_im@730' = '0.9'", "|S21| = 1.27279 at 730 MHz"]),
    "Touchstone frequency that overflows to inf in MHz": (
        {"a.s1p": _s1p("0.73 0.1 0\n1e308 0.2 0\n", unit="GHz"), "b.s1p": _s1p("0.73 0.1 0\n0.74 0.2 0\n", "GHz", "a=2")},
        ["a.s1p", "line 4 (frequency 1e308) is inf MHz, not a finite frequency"]),
    "Touchstone negative frequency": (
        {"a.s1p": _s1p("-730 0.1 0\n740 0.2 0\n"), "b.s1p": _s1p("-730 0.1 0\n740 0.2 0\n", parameters="a=2")},
        ["a.s1p", "line 3 (frequency -730) is -730 MHz, not a positive frequency"]),
    "Touchstone |S21| above 1": (
        {"a.s2p": _s2p("730 0.1 0 0.9 0 0.9 0 0.1 0\n740 0.1 0 1.5 0 0.9 0 0.1 0\n"),
         "b.s2p": _s2p("730 0.1 0 0.9 0 0.9 0 0.1 0\n740 0.1 0 0.9 0 0.9 0 0.1 0\n").replace("a=1", "a=2")},
        ["a.s2p", "line 4 (frequency 740)", "|S21| = 1.5 at 740 MHz exceeds 1.001"]),
    "Touchstone NaN": (
        {"a.s1p": _s1p("730 0.1 0\n740 nan 0\n"), "b.s1p": _s1p("730 0.1 0\n740 0.2 0\n", parameters="a=2")},
        ["a.s1p", "line 4 (frequency 740): S11 at 740 MHz is not a finite number (nan"]),
    "Touchstone screw parameter with an empty name": (
        {"a.s1p": _s1p("730 0.1 0\n740 0.2 0\n", parameters="=1; b=2"),
         "b.s1p": _s1p("730 0.1 0\n740 0.2 0\n", parameters="a=3; b=4")},
        ["a.s1p", "parameter '=1' in the Parameters comment has an empty name"]),
}


def _no_traceback(result) -> None:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and isinstance(result.exception, SystemExit)


@pytest.mark.parametrize("case", IMPLAUSIBLE)
def test_import_refuses_physically_implausible_data(run, tmp_path, case):
    source, expected = IMPLAUSIBLE[case]
    if isinstance(source, str):
        path = tmp_path / "pairs.csv"
        path.write_text(source)
    else:
        path = tmp_path / "sweeps"
        path.mkdir()
        for name, text in source.items():
            (path / name).write_text(text)
    result = run("dataset", "import", path, "--out", tmp_path / "out.h5")
    _no_traceback(result)
    message = " ".join(result.output.split())  # one paragraph, however the console wrapped it
    assert str(path) in message
    for text in expected:
        assert text in message
    assert not (tmp_path / "out.h5").exists()


def test_a_data_set_whose_s11_is_stored_as_real_numbers_is_refused(run, tmp_path):
    import h5py
    import numpy as np

    from tests.data.test_importers import small_dataset
    from tunekit.data.dataset import write_dataset

    path = write_dataset(tmp_path / "pairs.h5", small_dataset())
    with h5py.File(path, "r+") as f:
        magnitude = np.abs(f["s11"][:])
        del f["s11"]
        f.create_dataset("s11", data=magnitude)  # |S11| only: read as complex, its phase would be 0
    result = run("dataset", "info", path)
    _no_traceback(result)
    message = " ".join(result.output.split())
    assert str(path) in message and "'s11' is stored as float64 numbers, not complex" in message
