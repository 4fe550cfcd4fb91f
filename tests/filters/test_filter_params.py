"""The filter models declare their recipe parameters in ``tunekit.filters.params``, which imports no
torch: ``tunekit list filter``, ``tunekit schema`` and ``tunekit validate --no-build`` read them without
importing torch or tensordict, a None default shows the preset values it stands for, and what needs
the physics is still found when the filter is built."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tunekit.data import params as data_params
from tunekit.filters import params as filter_params

ROOT = Path(__file__).resolve().parents[2]
BUILTIN_FILTERS = {"coupling-matrix": filter_params.CouplingMatrixParams, "combline": filter_params.ComblineParams,
                   "surrogate": data_params.SurrogateParams, "measured": data_params.MeasuredParams}

NO_TORCH = """
heavy = sorted(m for m in ("torch", "tensordict") if m in sys.modules)
assert not heavy, f"imported {heavy}"
"""


def run_python(code: str) -> str:
    """``code`` in a fresh interpreter with the built-in plugins only (as the tests load them); its stdout."""
    env = {**os.environ, "TUNEKIT_DISABLE_PLUGIN_AUTOLOAD": "1"}
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code) + NO_TORCH], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env=env)
    assert done.returncode == 0, f"stdout:\n{done.stdout}\nstderr:\n{done.stderr}"
    return done.stdout


def test_filter_params_and_descriptions_import_no_torch():
    out = run_python("""
        import json, sys
        import tunekit.filters.presets  # the presets too
        from tunekit.cli import loaded_plugins  # what 'tunekit list' reads the registries through

        registry = loaded_plugins().registry("filter")
        rows = []
        for component in registry:
            model = component.params
            model.model_json_schema()
            rows.append({"name": component.name, "description": component.description, "model": model.__name__,
                         "fields": {name: field.description for name, field in model.model_fields.items()}})
            assert not component.loaded, component
        print(json.dumps(rows))
    """)
    rows = {row["name"]: row for row in json.loads(out)}
    assert set(BUILTIN_FILTERS) <= set(rows)
    for name, model in BUILTIN_FILTERS.items():
        assert rows[name]["model"] == model.__name__
        assert rows[name]["description"], name
        assert all(rows[name]["fields"].values()), f"{name}: a parameter without a description"


def test_list_schema_and_validate_no_build_import_no_torch():
    out = run_python("""
        import io, json, sys
        from contextlib import redirect_stdout
        from tunekit.cli import cli

        text = io.StringIO()
        with redirect_stdout(text):
            cli.main(["list", "filter", "--json"], standalone_mode=False)
        rows = json.loads(text.getvalue())
        from tunekit.commands.schema import _component_table
        from tunekit.cli import loaded_plugins
        table = _component_table(loaded_plugins().registry("filter"), {})
        assert table["allOf"]
        from tunekit.recipe import recipe_from_dict
        recipe_from_dict({"filter": {"kind": "coupling-matrix", "preset": "cavity-12", "q_unloaded": 5700,
                                     "design_return_loss_db": 25}})
        recipe_from_dict({"filter": {"kind": "combline", "preset": "chebyshev-6", "q_unloaded": 30.0}})
        print(json.dumps([row["name"] for row in rows]))
    """)
    assert set(BUILTIN_FILTERS) <= set(json.loads(out))


def test_each_class_takes_the_registered_model(fresh_plugins):
    registry = fresh_plugins.registry("filter")
    for name, model in BUILTIN_FILTERS.items():
        component = registry.get(name)
        assert component.params is model
        assert component.cls.Params is model  # Component.cls checks it too


def test_the_bench_table_has_one_model():
    from tunekit.filters.bench import BenchEffects

    assert BenchEffects is filter_params.BenchEffects


def test_list_shows_the_generic_values_and_the_presets_that_change_them():
    env = {**os.environ, "TUNEKIT_DISABLE_PLUGIN_AUTOLOAD": "1", "COLUMNS": "200"}
    done = subprocess.run([sys.executable, "-m", "tunekit", "list", "filter", "coupling-matrix"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert "combline" not in text.split("\n")[0]  # only the component asked for
    assert "generic 0.7" in text and "generic 201" in text  # sensitivity, num_points
    assert "cavity-12: 501" in text and "paper-4: 0.35" in text and "easy-2: 101" in text
    assert "folded-6-2 with coupling_screws: 0.15" in text  # OPTION_VALUES

    done = subprocess.run([sys.executable, "-m", "tunekit", "list", "filter", "coupling-matrix", "--json"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, env=env)
    (row,) = json.loads(done.stdout)
    fields = {p["name"]: p for p in row["parameters"]}
    assert fields["sensitivity"]["default"] is None  # None stays the recipe-level default
    assert fields["sensitivity"]["preset_values"]["generic"] == 0.7
    assert fields["num_points"]["preset_values"] == {"generic": 201, "easy-2": 101, "cavity-12": 501}
    assert "preset_values" not in fields["bench"]


def test_every_none_default_names_what_it_stands_for():
    from tunekit.filters.presets import COMBLINE_PRESETS, GENERIC, combline_values, preset_values

    cm = filter_params.CouplingMatrixParams.model_fields
    for key in GENERIC:
        assert cm[key].default is None
        assert cm[key].json_schema_extra["preset_values"]["generic"] == (
            list(GENERIC[key]) if isinstance(GENERIC[key], tuple) else GENERIC[key])
    assert preset_values("cavity-12")["num_points"] == 501  # presets keep overriding
    cb = filter_params.ComblineParams.model_fields
    for key, field in cb.items():
        if field.default is None:
            shown = field.json_schema_extra["preset_values"]
            for preset in COMBLINE_PRESETS:
                value = combline_values(preset)[key]
                assert shown.get(preset, shown.get("generic")) == (list(value) if isinstance(value, tuple) else value)


def test_schema_shows_the_preset_values():
    from tunekit.commands.schema import recipe_schema

    schema = recipe_schema()
    then = next(rule["then"] for rule in schema["properties"]["filter"]["allOf"]
                if rule["if"]["properties"]["kind"]["const"] == "coupling-matrix")
    assert then["properties"]["sensitivity"]["default"] is None
    assert then["properties"]["sensitivity"]["preset_values"]["generic"] == 0.7


# the table checks agree with the constructor: each problem the table shows, building shows in the same words
TABLES = [
    {"return_loss_db": 35.0},
    {"passband_mhz": (731.0, 747.0), "centre_mhz": 739.0},
    {"preset": "none"},
    {"preset": None, "order": 4},
    {"span_mhz": 10.0},
    {"num_points": 2},
    {"transmission_zeros_mhz": [740.0]},
    {"transmission_zeros_mhz": [700.0, 710.0, 760.0, 770.0]},
    {"transmission_zeros_mhz": [700.0, 700.0]},
    {"num_screws": 5},
    {"num_screws": 5, "coupling_screws": True},
    {"preset": "folded-4-2", "num_screws": 3, "coupling_screws": True},
    {"screw_limits": [(-3.0, 3.0)] * 3},
    {"nonlinearity": 0.5},
    {"nonlinearity": -0.2, "screw_limits": [(-1.0, 6.0)] * 4},
    {"rejection_masks": [(600.0, 650.0, 30.0)]},
    {"rejection_masks": [(740.0, 750.0, 30.0)]},
    {"q_unloaded": [3000.0] * 3},
    {"non_resonating": [2]},
    {"dispersion_cutoff_mhz": 730.0},
    {"dispersion_cutoff_mhz": 500.0, "dispersion_slope": 0.1},
    {"screw_curvatures": [[[0.0]]]},
    {"port_coupling_screws": True, "num_screws": 4},
]


@pytest.mark.parametrize("table", TABLES, ids=lambda t: ",".join(t))
def test_the_table_checks_word_problems_as_building_does(table):
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter, FilterParameterError

    model = filter_params.CouplingMatrixParams(**table)
    found = filter_params.CouplingMatrixParams.check_params(model)
    assert found, table
    with pytest.raises(FilterParameterError) as info:
        CouplingMatrixFilter(**table)
    assert found == info.value.problems


def test_a_table_that_fits_has_no_table_problems():
    for preset in ("paper-4", "easy-2", "chebyshev-6", "folded-4-2", "folded-6-2", "chebyshev-8", "cavity-12"):
        model = filter_params.CouplingMatrixParams(preset=preset, coupling_screws=True, port_coupling_screws=True)
        assert filter_params.CouplingMatrixParams.check_params(model) == []


def test_a_physics_problem_is_still_reported_by_building(fresh_plugins, tmp_path):
    from tunekit.errors import RecipeError
    from tunekit.filters.coupling_matrix import FilterParameterError
    from tunekit.recipe import recipe_from_dict

    table = {"kind": "coupling-matrix", "preset": "cavity-12", "q_unloaded": 5700, "design_return_loss_db": 25}
    recipe = recipe_from_dict({"filter": dict(table)})  # the table fits: no physics at validation
    # built from a recipe, the physics problem is the recipe's, named by its key
    with pytest.raises(RecipeError, match=r"Invalid recipe: filter\.return_loss_db: even the perfectly tuned design"):
        recipe.build("filter", device="cpu")
    # built directly, the filter's own error
    from tunekit.filters import CouplingMatrixFilter

    with pytest.raises(FilterParameterError, match=r"filter\.return_loss_db: even the perfectly tuned design misses"):
        CouplingMatrixFilter(**{k: v for k, v in table.items() if k != "kind"})
    # a table problem is still a recipe error, as before
    with pytest.raises(RecipeError, match=r"filter\.return_loss_db.*the spec asks 40 dB"):
        recipe_from_dict({"filter": {"kind": "coupling-matrix", "return_loss_db": 40}})
    # a combline whose nominal design misses its spec: found by building
    recipe = recipe_from_dict({"filter": {"kind": "combline", "q_unloaded": 30.0}})
    from tunekit.filters.combline import ComblineParameterError

    with pytest.raises(RecipeError, match="nominal design misses its spec"):
        recipe.build("filter", device="cpu")
    with pytest.raises(ComblineParameterError, match="nominal design misses its spec"):
        recipe.component("filter").component.cls(q_unloaded=30.0)
    with pytest.raises(RecipeError, match=r"filter\.screw_contact.*must lie beyond"):
        recipe_from_dict({"filter": {"kind": "combline", "screw_contact": 3.2}})


def test_validate_reports_the_physics_problem_and_no_build_skips_it(tmp_path):
    recipe = tmp_path / "bad.toml"
    recipe.write_text('extends = "tunekit:agents/td3.toml"\n[filter]\nkind = "coupling-matrix"\npreset = "cavity-12"\n'
                      "q_unloaded = 5700\ndesign_return_loss_db = 25\n")
    env = {**os.environ, "TUNEKIT_DISABLE_PLUGIN_AUTOLOAD": "1", "COLUMNS": "200"}
    built = subprocess.run([sys.executable, "-m", "tunekit", "validate", str(recipe)], cwd=ROOT, capture_output=True,
                           text=True, timeout=300, env=env)
    assert built.returncode == 2, built.stdout + built.stderr
    message = " ".join(built.stderr.split())
    # named by the recipe's key and line, as a table problem is
    assert (f"error: Invalid recipe in {recipe}: filter.return_loss_db (bad.toml line 2): even the perfectly tuned "
            "design misses the spec") in message
    assert "Traceback" not in built.stderr
    tables = subprocess.run([sys.executable, "-m", "tunekit", "validate", "--no-build", str(recipe)], cwd=ROOT,
                            capture_output=True, text=True, timeout=120, env=env)
    assert tables.returncode == 0, tables.stderr
    assert "components not built (--no-build)" in " ".join(tables.stdout.split())
