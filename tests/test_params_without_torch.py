"""Observations, reward terms, transfer strategies and hardware components declare their recipe
parameters in modules that import no torch (``tunekit.<kind>.params``), so ``tunekit list``,
``tunekit schema`` and ``tunekit validate --no-build`` read them without importing torch or
tensordict; the classes take the same models (``Params``) when they are built."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
KINDS = ("observation", "reward", "transfer", "hardware")

NO_TORCH = """
heavy = sorted(m for m in ("torch", "tensordict") if m in sys.modules)
assert not heavy, f"imported {heavy}"
"""


def run_python(code: str) -> str:
    """Run ``code`` in a fresh interpreter (so sys.modules starts empty); its stdout."""
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code) + NO_TORCH], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, f"stdout:\n{done.stdout}\nstderr:\n{done.stderr}"
    return done.stdout


@pytest.mark.parametrize("kind", KINDS)
def test_registry_params_and_descriptions_import_no_torch(kind):
    out = run_python(f"""
        import json, sys
        from tunekit.cli import loaded_plugins  # what 'tunekit list' reads the registries through

        registry = loaded_plugins().registry({kind!r})
        rows = []
        for component in registry:
            model = component.params
            model.model_json_schema()
            rows.append({{"name": component.name, "description": component.description,
                          "fields": {{name: field.description for name, field in model.model_fields.items()}}}})
            assert not component.loaded, component
        print(json.dumps(rows))
    """)
    rows = json.loads(out)
    assert rows
    for row in rows:
        assert row["description"], row["name"]
        assert all(row["fields"].values()), f"{row['name']}: a parameter without a description"


@pytest.mark.parametrize("kind", KINDS)
def test_tunekit_list_imports_no_torch(kind):
    out = run_python(f"""
        import sys
        from tunekit.cli import cli

        cli.main(["list", {kind!r}, "--json"], standalone_mode=False)
    """)
    names = {row["name"] for row in json.loads(out)}
    assert names


def test_schema_tables_of_these_kinds_import_no_torch():
    run_python(f"""
        import sys
        from tunekit.cli import loaded_plugins
        from tunekit.commands.schema import _component_table

        plugins = loaded_plugins()
        for kind in {KINDS!r}:
            table = _component_table(plugins.registry(kind), {{}})
            assert table["allOf"], kind
    """)


@pytest.mark.parametrize("recipe", sorted(str(p.relative_to(ROOT)) for p in (ROOT / "recipes" / "bench").glob("*.toml")))
def test_validate_no_build_of_a_bench_file_imports_no_torch(recipe):
    run_python(f"""
        import sys
        from tunekit.cli import cli

        cli.main(["validate", "--no-build", {recipe!r}], standalone_mode=False)
    """)


def test_a_bad_robot_table_is_found_without_torch():
    """check_params of a robot (it builds the robot) and of ``robots`` run from the params model."""
    out = run_python("""
        import sys
        from tunekit.cli import loaded_plugins

        hardware = loaded_plugins().registry("hardware")
        serial = hardware.get("serial-robot")
        print(serial.check_params(serial.params(url="socket://127.0.0.1:1", axes=["X", "Q"])))
        robots = hardware.get("robots")
        print(robots.check_params(robots.params(controllers=[{"kind": "serial-robot", "url": "x", "axes": ["X"]},
                                                             {"kind": "bench"}])))
    """)
    assert "axes ['X', 'Q'] must be distinct letters" in out
    assert "controllers.1.kind: 'bench' is not a robot" in out


@pytest.mark.parametrize("kind", KINDS)
def test_each_class_takes_its_registered_model(kind):
    import tunekit.plugins as plugins

    for component in plugins.registry(kind):
        cls = component.cls  # checks Params and check_params against the registered model
        assert cls.Params is component.params, component
        if kind != "hardware":  # a hardware component needs its tables (and, to connect, instruments)
            built = component.build({})
            assert type(built) is cls


def test_building_through_the_registry_validates_with_the_model():
    import pydantic

    import tunekit.plugins as plugins
    from tunekit.errors import TunekitError

    s11 = plugins.registry("observation").get("s11-db").build({"window": "passband", "window_mhz": [725.0, 753.0]})
    assert s11.window_name == "passband" and s11.window_mhz == (725.0, 753.0)
    direction = plugins.registry("reward").get("direction").build({"core": "window"})
    assert direction.window_name == "passband"
    mlp = plugins.registry("transfer").get("mlp").build({"hidden": [8]})
    assert mlp.hidden == [8]
    with pytest.raises(pydantic.ValidationError, match="window"):
        plugins.registry("observation").get("pca").build({"window": "nowhere"})

    from tunekit.observations import S11Db
    from tunekit.transfer import LinearMapping

    with pytest.raises(TunekitError, match="observation.windw"):
        S11Db(windw="full")
    assert LinearMapping().max_condition == 1e4


@pytest.mark.parametrize("name", ["bench", "scpi-vna", "serial-robot", "robots", "gantry-robot"])
def test_hardware_constructor_defaults_are_the_models(name):
    """A hardware class keeps its named (and positional) parameters; their defaults are read from the model."""
    import tunekit.plugins as plugins

    component = plugins.registry("hardware").get(name)
    signature = inspect.signature(component.cls.__init__)
    parameters = [p for p in list(signature.parameters.values())[1:]]
    assert [p.name for p in parameters] == list(component.params.model_fields)
    for parameter in parameters:
        field = component.params.model_fields[parameter.name]
        if field.is_required():
            assert parameter.default is parameter.empty, parameter.name
        else:
            assert parameter.default == field.default, parameter.name


def test_robot_built_with_model_defaults():
    from tunekit.hardware.params import SerialRobotParams
    from tunekit.hardware.serial_robot import SerialRobot

    robot = SerialRobot("socket://127.0.0.1:1")
    defaults = SerialRobotParams(url="socket://127.0.0.1:1")
    assert robot.axes == defaults.axes and robot.baudrate == defaults.baudrate
    assert robot.units_per_screw == defaults.units_per_screw


def test_params_modules_import_nothing_heavy():
    run_python("""
        import sys
        import tunekit.hardware.params, tunekit.observations.params, tunekit.rewards.params, tunekit.transfer.params

        assert "numpy" not in sys.modules
        allowed = {"tunekit", "tunekit.errors", "tunekit.hookspecs", "tunekit.limits", "tunekit.registry", "tunekit.settings"}
        allowed |= {f"tunekit.{kind}{part}" for kind in ("hardware", "observations", "rewards", "transfer")
                    for part in ("", ".params")}
        extra = sorted(m for m in sys.modules if m.startswith("tunekit") and m not in allowed)
        assert not extra, f"the params modules import {extra}"
    """)
