"""Every recipe shipped under recipes/ (searched recursively) validates against the installed plugins."""

from pathlib import Path

import pytest

from tunekit.recipe import load_recipe

ROOT = Path(__file__).resolve().parents[1]
RECIPES = sorted((ROOT / "recipes").rglob("*.toml"))


# Recipes of presets other branches add; until their preset is registered they must fail on it alone.
AWAITING_PRESET = {"recipes/scale/cavity-12.toml": "cavity-12"}


@pytest.mark.parametrize("path", RECIPES, ids=[str(p.relative_to(ROOT)) for p in RECIPES])
def test_shipped_recipe_validates(path, fresh_plugins):
    from tunekit.errors import RecipeError
    from tunekit.filters.presets import PRESETS

    preset = AWAITING_PRESET.get(str(path.relative_to(ROOT)))
    if preset is not None and preset not in PRESETS:
        with pytest.raises(RecipeError) as info:
            load_recipe(path)
        assert f"unknown preset {preset!r}" in str(info.value) and str(info.value).count("unknown") == 1
        pytest.skip(f"preset {preset!r} is not registered yet; the recipe fails on that alone")
    recipe = load_recipe(path)
    assert recipe.name


def test_each_recipe_says_how_to_run_it():
    for path in RECIPES:
        first = path.read_text(encoding="utf-8").lstrip().splitlines()[0]
        assert first.startswith("# tunekit "), f"{path} should start with the command that runs it"
