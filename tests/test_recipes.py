"""Every recipe shipped under recipes/ (searched recursively) validates against the installed plugins."""

from pathlib import Path

import pytest

from tunekit.recipe import load_recipe

ROOT = Path(__file__).resolve().parents[1]
RECIPES = sorted((ROOT / "recipes").rglob("*.toml"))


@pytest.mark.parametrize("path", RECIPES, ids=[str(p.relative_to(ROOT)) for p in RECIPES])
def test_shipped_recipe_validates(path, fresh_plugins):
    recipe = load_recipe(path)
    assert recipe.name


def test_each_recipe_says_how_to_run_it():
    for path in RECIPES:
        first = path.read_text(encoding="utf-8").lstrip().splitlines()[0]
        assert first.startswith("# tunekit "), f"{path} should start with the command that runs it"
