"""tunekit bench serve and tunekit bench journal-to-dataset."""

import numpy as np
from click.testing import CliRunner

from tunekit.cli import cli


def test_bench_serve_prints_ports_and_a_bench_file_that_validates(tmp_path, fresh_plugins):
    from tunekit.recipe import load_recipe

    path = tmp_path / "bench.toml"
    result = CliRunner().invoke(cli, ["bench", "serve", "--lifetime", "0.3", "--write", str(path), "--persona", "keysight-ena"])
    assert result.exit_code == 0, result.output
    assert "TCPIP::127.0.0.1::" in result.output and "socket://127.0.0.1:" in result.output
    recipe = load_recipe(path)
    table = recipe.component("hardware").params
    assert table.vna["dialect"] == "keysight-ena" and table.robot["axes"] == ["X", "Y"]


def test_journal_to_dataset(bench, tmp_path):
    from tunekit.data.dataset import read_dataset

    bench.measure()
    bench.move(np.array([0.1, 0.1]))
    bench.measure()
    bench.measure()  # the same position again: the latest sweep is kept
    out = tmp_path / "pairs.h5"
    result = CliRunner().invoke(cli, ["bench", "journal-to-dataset", str(bench.journal.folder), "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = read_dataset(out)
    assert data.num_pairs == 2 and data.source == "bench-journal"
