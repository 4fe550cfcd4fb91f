"""The model tuner on a bench: it aims with the recipe's simulator and turns the bench's screws."""

import json

import pytest
from click.testing import CliRunner

from .test_apply import bench_file, loop  # noqa: F401  (fixtures)


@pytest.fixture
def model_tuner_run(fresh_plugins, tmp_path):
    from tunekit.runfolder import RunFolder
    from tunekit.recipe import recipe_from_dict

    recipe = recipe_from_dict({
        "name": "bench-model-tuner", "seed": 1,
        "filter": {"kind": "coupling-matrix", "preset": "easy-2", "dtype": "float64"},
        "observation": {"kind": "s11-db"},
        "agent": {"kind": "model-tuner"},
        "env": {"max_steps": 40},
    })
    folder = RunFolder.create("bench-model-tuner", root=tmp_path / "runs", out=tmp_path / "runs" / "mt")
    folder.start(recipe, fresh_plugins.versions(), "cpu")
    return folder.path


def test_apply_tunes_the_loopback_unit_with_the_model_tuner(model_tuner_run, bench_file, loop, tmp_path):  # noqa: F811
    from tunekit.cli import cli

    out = tmp_path / "applied"
    result = CliRunner().invoke(cli, ["apply", str(model_tuner_run), "--bench", str(bench_file), "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "tuned" and report["margin_db"] >= 0
    # the start is 1.5 and 1.8 units from the standard position: a straight-line tuner needs about 8 moves
    assert report["steps"] <= 15
