"""Registries store component classes with a typed parameter model derived from the constructor."""

from typing import Annotated

import pydantic
import pytest
from pydantic import Field

from tunekit.errors import DuplicateComponentError, TunekitError, UnknownComponentError
from tunekit.registry import Registry, params_model


class Cavity:
    """A cavity.

    Args:
        q_unloaded: unloaded Q, dimensionless, > 0.
        centre_mhz: centre frequency in MHz; the long description
            goes on the next line.
    """

    def __init__(self, q_unloaded: Annotated[float, Field(gt=0)] = 3000.0, centre_mhz: float = 739.0,
                 device: str = "cpu"):
        self.q_unloaded, self.centre_mhz, self.device = q_unloaded, centre_mhz, device


def test_params_model_follows_the_constructor_signature():
    model = params_model(Cavity)
    assert list(model.model_fields) == ["q_unloaded", "centre_mhz"]  # device is runtime, not recipe
    assert model().q_unloaded == 3000.0
    assert model.model_fields["centre_mhz"].description == (
        "centre frequency in MHz; the long description goes on the next line.")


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
