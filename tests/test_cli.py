"""The command line: exit 0 on success, 2 on invalid input with one paragraph and no traceback."""

import json

import pytest
from click.testing import CliRunner

from tunekit.cli import cli
from tests.test_recipe import BASE


@pytest.fixture
def invoke(toy_plugins):
    runner = CliRunner()

    def _invoke(*args):
        return runner.invoke(cli, list(args), catch_exceptions=False)

    return _invoke


def test_validate_accepts_a_good_recipe(invoke, write):
    result = invoke("validate", str(write("small.toml", SMALL)), "seed=2")
    assert result.exit_code == 0, result.output
    assert "is valid" in result.output and "direction" in result.output


def test_validate_builds_the_components_and_refuses_one_that_is_not_a_filter_model(invoke, write):
    result = invoke("validate", str(write("toy.toml", BASE)), "seed=2")
    assert result.exit_code == 2 and "is not a tunekit FilterModel" in result.output, result.output


SMALL = """
name = "small"
seed = 1
[filter]
kind = "coupling-matrix"
preset = "easy-2"
[observation]
kind = "pca"
n_components = 4
num_samples = 50
[reward.direction]
kind = "direction"
weight = 10
[agent]
kind = "td3"
hidden_dims = [8]
buffer_size = 100
[env]
num_envs = 2
"""


@pytest.mark.parametrize(
    "text, overrides, expected",
    [
        (None, [], "does not exist"),
        ("seed = 1\n[filter\n", [], "line 2, column"),
        (BASE + "\n[filtre]\n", [], "did you mean 'filter'?"),
        (BASE.replace('"toy-agent"', '"toy-agnt"'), [], "did you mean 'toy-agent'?"),
        (BASE.replace("num_screws = 4", "q_unloaded = -3.0"), [], "greater than 0"),
        (BASE, ["agent.lr_actr=0.1"], "override 'agent.lr_actr=0.1'"),
        ('extends = "loop.toml"\n', [], "cycle"),
    ],
    ids=["missing-file", "toml-syntax", "unknown-table", "unknown-kind", "out-of-range", "bad-override", "cycle"],
)
def test_bad_input_exits_2_with_a_clear_message(invoke, write, tmp_path, text, overrides, expected):
    path = tmp_path / "missing.toml" if text is None else write("loop.toml", text)
    result = invoke("validate", str(path), *overrides)
    assert result.exit_code == 2
    assert expected in result.output
    assert "Traceback" not in result.output


def test_plugins_lists_builtins_and_test_plugin_as_json(invoke):
    result = invoke("plugins", "--json")
    assert result.exit_code == 0
    data = json.loads(result.output)
    names = {p["name"]: p for p in data["plugins"]}
    assert names["tunekit"]["builtin"] and names["example"]["components"]["filter"] == ["toy-filter"]


def test_list_shows_parameters_with_defaults_and_descriptions(invoke):
    result = invoke("list", "filter", "--json")
    rows = {row["name"]: row for row in json.loads(result.output)}
    q = {p["name"]: p for p in rows["toy-filter"]["parameters"]}["q_unloaded"]
    assert (q["default"], q["description"]) == (3000.0, "unloaded quality factor, > 0")
    table = invoke("list", "filters")
    assert table.exit_code == 0 and "q_unloaded" in table.output


def test_list_of_an_unknown_kind_suggests(invoke):
    result = invoke("list", "filtr")
    assert result.exit_code == 2 and "did you mean 'filter'?" in result.output


def test_resume_of_a_folder_that_is_not_a_run(invoke, tmp_path):
    result = invoke("run", "--resume", str(tmp_path))
    assert result.exit_code == 2 and "not a tunekit run folder" in result.output
