"""``tunekit schema``: a JSON Schema of recipes that accepts every shipped recipe and catches typos."""

import json
import tomllib
from pathlib import Path

import pytest
from click.testing import CliRunner

from tunekit.cli import cli
from tunekit.commands.schema import recipe_schema

jsonschema = pytest.importorskip("jsonschema")
ROOT = Path(__file__).resolve().parents[1]
RECIPES = sorted((ROOT / "recipes").rglob("*.toml")) + sorted((ROOT / "plugins").rglob("recipes/*.toml"))


@pytest.fixture
def validator(toy_plugins):
    schema = recipe_schema(toy_plugins)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def errors(validator, text: str) -> list[str]:
    return [f"{e.json_path}: {e.message}" for e in validator.iter_errors(tomllib.loads(text))]


def test_every_shipped_recipe_is_valid(validator):
    for path in RECIPES:
        if "lc-ladder" in path.name:
            continue  # its kind is registered only where the plugin is installed
        assert errors(validator, path.read_text()) == [], path


def test_kinds_include_the_installed_plugins(validator):
    kinds = validator.schema["properties"]["filter"]["properties"]["kind"]["enum"]
    assert {"coupling-matrix", "toy-filter"} <= set(kinds)


def test_typos_and_bad_values_are_caught(validator):
    found = errors(validator, '[filter]\nkind = "coupling-matrix"\nq_unlodaed = 3\n[env]\nmax_step = 3\nnum_envs = 0\n'
                              '[reward.goal]\nweight = "high"\n')
    assert any("q_unlodaed" in e for e in found)
    assert any("max_step" in e for e in found)
    assert any(e.startswith("$.env.num_envs") for e in found)
    assert any(e.startswith("$.reward.goal.weight") for e in found)


def test_a_child_recipe_without_kind_is_not_held_to_required_parameters(validator):
    assert errors(validator, 'extends = "tunekit:agents/td3.toml"\n[agent]\nlearning_starts = 10\n') == []


def test_the_command_writes_it(toy_plugins, tmp_path):
    result = CliRunner().invoke(cli, ["schema", "--out", str(tmp_path / "recipe.schema.json")])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "recipe.schema.json").read_text())["title"] == "tunekit recipe"
