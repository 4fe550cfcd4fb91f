"""Registries store component classes with a typed parameter model: declared (``Params``) or the constructor's."""

from typing import Annotated

import pydantic
import pytest
from pydantic import Field

from tunekit.errors import DuplicateComponentError, TunekitError, UnknownComponentError
from tunekit.registry import ComponentParams, Registry, params_model, validate_params


class Cavity:
    """A cavity, as a third-party plugin might write it: no params model, a typed constructor.

    Args:
        q_unloaded: unloaded Q (a docstring the registry does not read).
    """

    def __init__(self, q_unloaded: Annotated[float, Field(gt=0)] = 3000.0,
                 centre_mhz: Annotated[float, Field(description="centre frequency, MHz")] = 739.0,
                 device: str = "cpu"):
        self.q_unloaded, self.centre_mhz, self.device = q_unloaded, centre_mhz, device


def test_params_model_follows_the_constructor_signature_without_a_declared_model():
    model = params_model(Cavity)
    assert list(model.model_fields) == ["q_unloaded", "centre_mhz"]  # device is runtime, not recipe
    assert model().q_unloaded == 3000.0
    assert model.model_fields["centre_mhz"].description == "centre frequency, MHz"
    assert model.model_fields["q_unloaded"].description is None


CentreMhz = Annotated[float, Field(gt=0, description="centre frequency, MHz")]


class ResonatorParams(ComponentParams):
    q_unloaded: Annotated[float, Field(gt=0)] = Field(3000.0, description="unloaded Q")
    centre_mhz: CentreMhz = 739.0


class SteppedParams(ResonatorParams):
    centre_mhz: CentreMhz = 1000.0  # a new default, same type: constraint and description stay
    steps: Annotated[int, Field(ge=1)] = Field(4, description="steps of the tuning screw")


class Resonator:
    Params = ResonatorParams

    def __init__(self, *, device: str = "cpu", **params):
        self.params = validate_params(self.Params, params, "filter")
        self.device = device


class Stepped(Resonator):
    Params = SteppedParams


def test_a_declared_params_model_is_the_model_and_subclasses_add_only_what_they_change():
    assert params_model(Resonator) is ResonatorParams
    model = params_model(Stepped)
    assert list(model.model_fields) == ["q_unloaded", "centre_mhz", "steps"]
    assert model().centre_mhz == 1000.0
    assert model.model_fields["centre_mhz"].description == "centre frequency, MHz"
    registry = Registry("filter")
    component = registry.add(Stepped, "stepped", "tunekit")
    built = component.build({"steps": 2}, device="meta")
    assert (built.params.steps, built.params.q_unloaded, built.device) == (2, 3000.0, "meta")


def test_a_params_model_must_refuse_unknown_keys_and_direct_construction_names_the_key():
    class Loose(pydantic.BaseModel):
        gain: float = 1.0

    class Bad:
        Params = Loose

    with pytest.raises(TunekitError, match="must refuse unknown keys"):
        Registry("filter").add(Bad, "bad", "someone")
    with pytest.raises(TunekitError, match=r"filter.q_unloaded = -1.0: Input should be greater than 0"):
        Resonator(q_unloaded=-1.0)
    with pytest.raises(TunekitError, match=r"filter.q_unlodaed: Extra inputs are not permitted"):
        Resonator(q_unlodaed=1.0)


def test_params_model_rejects_unknown_keys_and_constraint_violations():
    model = params_model(Cavity)
    with pytest.raises(pydantic.ValidationError, match="extra"):
        model(q_unloded=1.0)
    with pytest.raises(pydantic.ValidationError, match="greater than 0"):
        model(q_unloaded=-5)


def test_unannotated_parameter_is_refused_at_registration():
    class Bad:
        def __init__(self, x=1):
            self.x = x

    with pytest.raises(TunekitError, match="'x' has no type annotation"):
        Registry("filter").add(Bad, "bad", "someone")


def test_unknown_name_lists_installed_and_suggests_the_closest():
    registry = Registry("filter")
    registry.add(Cavity, "coupling-matrix", "tunekit")
    registry.add(Cavity, "surrogate", "tunekit")
    with pytest.raises(UnknownComponentError) as info:
        registry.get("coupling-matrx")
    message = str(info.value)
    assert "did you mean 'coupling-matrix'?" in message
    assert "Installed: coupling-matrix, surrogate." in message


def test_duplicate_names_are_an_error_naming_both_owners():
    registry = Registry("reward")
    registry.add(Cavity, "goal", "tunekit")
    with pytest.raises(DuplicateComponentError) as info:
        registry.add(Cavity, "goal", "tunekit-extra-rewards")
    assert "'tunekit'" in str(info.value) and "'tunekit-extra-rewards'" in str(info.value)


def test_build_passes_runtime_arguments_the_class_accepts():
    registry = Registry("filter")
    component = registry.add(Cavity, "cavity", "tunekit")
    built = component.build({"q_unloaded": 500.0}, device="cuda", unrelated=1)
    assert (built.q_unloaded, built.device) == (500.0, "cuda")


# -- lazy registration: "module:Class" with the declared model ---------------------------------------

class LazyParams(ComponentParams):
    """Parameters of a lazily registered cavity."""

    gap_mm: float = Field(1.0, gt=0, description="gap")


class LazyCavity:
    """A cavity registered by path.

    More text.
    """

    Params = LazyParams

    def __init__(self, **params):
        self.params = validate_params(LazyParams, params, "filter")


class OtherParams(ComponentParams):
    gap_mm: float = 2.0


def test_a_component_registered_by_path_is_imported_only_when_built():
    registry = Registry("filter")
    component = registry.add(f"{__name__}:LazyCavity", "lazy", "me", params=LazyParams)
    assert not component.loaded
    assert component.params is LazyParams and component.description == "A cavity registered by path."
    assert not component.loaded  # params and description came without importing
    built = component.build({"gap_mm": 3.0})
    assert component.loaded and isinstance(built, LazyCavity) and built.params.gap_mm == 3.0


def test_a_path_registration_without_params_derives_them_from_the_class():
    component = Registry("filter").add(f"{__name__}:Cavity", "cavity", "me")
    assert set(component.params.model_fields) == set(params_model(Cavity).model_fields)
    assert component.loaded


def test_a_path_registration_whose_model_is_not_the_classes_is_refused_when_loaded():
    component = Registry("filter").add(f"{__name__}:LazyCavity", "lazy", "me", params=OtherParams)
    with pytest.raises(TunekitError, match="registered with params=OtherParams.*takes LazyParams"):
        component.cls


@pytest.mark.parametrize("target, message", [
    ("not a path", "not a class or a 'module:Class' path"),
    ("tunekit_no_such_module:Thing", "does not import"),
    (f"{__name__}:NoSuchClass", "has no 'NoSuchClass'"),
    (f"{__name__}:validate_params", "is not a class"),
])
def test_a_bad_path_is_named(target, message):
    registry = Registry("filter")
    with pytest.raises(TunekitError, match=message):
        component = registry.add(target, "thing", "me")
        component.cls


def test_a_params_model_given_by_path_is_imported_when_the_parameters_are_first_read():
    component = Registry("filter").add(f"{__name__}:LazyCavity", "lazy", "me", params=f"{__name__}:LazyParams")
    assert isinstance(component._declared, str)  # registering imported nothing
    assert component.params is LazyParams and not component.loaded
    assert component.build({"gap_mm": 2.0}).params.gap_mm == 2.0 and component.loaded


@pytest.mark.parametrize("params, message", [
    ("not a path", "is not a parameter model or a 'module:Model' path"),
    (f"{__name__}:LazyCavity", "must be a tunekit.registry.ComponentParams subclass"),
])
def test_a_bad_params_path_is_named(params, message):
    with pytest.raises(TunekitError, match=message):
        Registry("filter").add(f"{__name__}:LazyCavity", "lazy", "me", params=params).params


def test_listing_one_kind_reads_only_that_kinds_parameter_models():
    import subprocess
    import sys

    code = ("import sys\nfrom tunekit.cli import cli\ncli.main(['list', 'agent', '--json'], standalone_mode=False)\n"
            "print('LOADED', sorted(m for m in sys.modules if m.startswith('tunekit.') and m.endswith('.params')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**__import__("os").environ, "TUNEKIT_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "LOADED ['tunekit.agents.params']", out.stdout[-300:]


def _full_parse_docstring(source: str, name: str):
    import ast

    node = next((n for n in ast.parse(source).body if isinstance(n, ast.ClassDef) and n.name == name), None)
    return None if node is None else ast.get_docstring(node)


@pytest.mark.parametrize("source", [
    '"""Module.\n\nclass A:\n    """\n\nclass A:\n    """real"""\n',
    "x = '''\nclass A:\n    \"\"\"fake\"\"\"\n'''\nclass A:\n    'real'\n",
    '# class A:\nclass A(\n    object,\n):\n    """multi\n\nclass A: no\n    """\n    x = 1\n',
    'class A: "one line"\n',
    'class A:\n    "a" "b"\n',
    'class A:\n    ("a"\n     "b")\n',
    'class A:\n    "a" \\\n    "b"\n',
    'class A:\n    """doc""" + x\n',
    'class A:\n    x = 1\n    """not the docstring"""\n',
    'class A:\n    def f(self):\n        """f\'s"""\n',
    'class AB:\n    "ab"\nclass A:\n    "a"\n',
    'class A:\n    "first"\nclass A:\n    "second"\n',
    's = "class A:"\nclass A:\n    r"""raw \\ doc"""\n',
    'class A:\n    """it\'s "quoted" \\""" still"""\n',
])
def test_a_class_docstring_read_from_its_opening_lines_is_the_full_parses(source):
    import ast

    from tunekit.registry import _class_block

    node = _class_block(source, "A")
    assert node is not None
    assert ast.get_docstring(node) == _full_parse_docstring(source, "A")


def test_every_installed_components_description_is_read_without_a_full_parse():
    import ast
    import importlib.util

    from tunekit.plugins import get_plugins
    from tunekit.registry import _class_block

    plugins = get_plugins()
    for kind in plugins.registries:
        for component in plugins.registry(kind):
            module, _, qualname = component.target.partition(":")
            source = importlib.util.find_spec(module).loader.get_source(module)
            node = _class_block(source, qualname)
            assert node is not None, component.target
            assert ast.get_docstring(node) == _full_parse_docstring(source, qualname), component.target
