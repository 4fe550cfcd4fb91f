"""Registries of component classes, one per component kind.

A component is a plain class whose keyword constructor a recipe table maps onto one to one
(``[filter] kind = "coupling-matrix" ...`` is ``CouplingMatrixFilter(preset=..., ...)``). Its
parameters are declared once, in one of two ways:

- a ``Params`` class attribute, a ``ComponentParams`` (pydantic) model with a description and the
  constraints of every field; models inherit, so a variant declares only what it adds or changes
  (``TD3Params(OffPolicyParams)``); the constructor takes those fields as keywords;
- otherwise the typed constructor signature itself (descriptions and constraints in
  ``Annotated[float, Field(gt=0, description=...)]``), from which the registry derives the model.

Either way ``tunekit list``, ``tunekit schema`` and recipe validation read the same model.

Parameters named in ``RUNTIME_PARAMETERS`` (the torch device) are supplied by the runner, never by
the recipe.
"""

from __future__ import annotations

import inspect
import re
import typing
from dataclasses import dataclass
from typing import Any, TypeVar

import pydantic
from pydantic import BaseModel, ConfigDict

from tunekit.errors import DuplicateComponentError, TunekitError, UnknownComponentError

RUNTIME_PARAMETERS = ("device",)

KINDS = {
    "filter": "filter model",
    "observation": "observation",
    "reward": "reward term",
    "agent": "agent",
    "transfer": "transfer strategy",
    "hardware": "hardware backend",
}


@dataclass(frozen=True)
class Component:
    """A registered component class.

    Attributes:
        kind: registry it lives in (``filter``, ``reward``, ...).
        name: the ``kind = "..."`` value a recipe uses.
        cls: the class.
        params: pydantic model of its recipe parameters.
        owner: plugin that registered it (distribution name, or ``tunekit`` for built-ins).
    """

    kind: str
    name: str
    cls: type
    params: type[BaseModel]
    owner: str

    @property
    def description(self) -> str:
        doc = inspect.getdoc(self.cls) or ""
        return doc.strip().split("\n\n")[0].replace("\n", " ")

    def build(self, params: BaseModel | dict[str, Any], **runtime: Any):
        """Instantiate with validated ``params`` plus the runtime arguments the class accepts."""
        if isinstance(params, dict):
            params = self.params(**params)
        kwargs = {k: getattr(params, k) for k in type(params).model_fields}
        accepted = inspect.signature(self.cls.__init__).parameters
        kwargs.update({k: v for k, v in runtime.items() if k in accepted})
        return self.cls(**kwargs)


# inf and NaN are refused (a learning rate, a weight, a limit at inf switches a check off); a
# parameter where inf means something (q_unloaded: lossless) says Field(allow_inf_nan=True).
PARAMS_CONFIG = ConfigDict(extra="forbid", arbitrary_types_allowed=True, protected_namespaces=(), allow_inf_nan=False)


class ComponentParams(BaseModel):
    """Base of a component's declared parameter model: unknown keys, inf and NaN are refused.

    Subclass it, one field per recipe parameter, each with a description (and constraints); set it
    as the component's ``Params`` attribute. A subclass of another component's model inherits its
    fields and redeclares only those whose default it changes.
    """

    model_config = PARAMS_CONFIG


P = TypeVar("P", bound=BaseModel)


def validate_params(model: type[P], values: dict[str, Any], table: str) -> P:
    """``model(**values)``, a failure as one ``TunekitError`` naming each ``table.key`` and what is wrong."""
    try:
        return model(**values)
    except pydantic.ValidationError as exc:
        problems = []
        for error in exc.errors():
            key = ".".join(str(p) for p in (table, *error["loc"]))
            got = "" if error["type"] in ("missing", "extra_forbidden") else f" = {error.get('input')!r}"
            problems.append(f"{key}{got}: {error['msg']}")
        raise TunekitError("; ".join(problems)) from None


def params_model(cls: type) -> type[BaseModel]:
    """The pydantic model of the recipe parameters of ``cls``: its ``Params``, else its signature's."""
    declared = cls.__dict__.get("Params", getattr(cls, "Params", None))
    if declared is not None:
        if not (inspect.isclass(declared) and issubclass(declared, BaseModel)):
            raise TunekitError(f"component {cls.__qualname__}: Params must be a pydantic model class "
                               f"(a tunekit.registry.ComponentParams subclass), got {declared!r}")
        if declared.model_config.get("extra") != "forbid":
            raise TunekitError(f"component {cls.__qualname__}: {declared.__qualname__} must refuse unknown keys "
                               "(subclass tunekit.registry.ComponentParams, or set extra='forbid')")
        return declared
    return signature_model(cls)


def signature_model(cls: type) -> type[BaseModel]:
    """A pydantic model of the constructor parameters of ``cls`` (runtime parameters excluded)."""
    signature = inspect.signature(cls.__init__)
    try:
        hints = typing.get_type_hints(cls.__init__, include_extras=True)
    except Exception as exc:
        raise TunekitError(f"component {cls.__qualname__}: its constructor annotations do not resolve ({exc})") from exc
    fields: dict[str, Any] = {}
    for name, parameter in list(signature.parameters.items())[1:]:
        if parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD) or name in RUNTIME_PARAMETERS:
            continue
        if name not in hints:
            raise TunekitError(
                f"component {cls.__qualname__}: constructor parameter {name!r} has no type annotation; "
                "every recipe parameter needs one so the recipe can be validated"
            )
        default = ... if parameter.default is parameter.empty else parameter.default
        fields[name] = (hints[name], default)
    return pydantic.create_model(f"{cls.__name__}Params", __config__=PARAMS_CONFIG, **fields)


class Registry:
    """Component classes of one kind, keyed by name."""

    def __init__(self, kind: str):
        self.kind = kind
        self.label = KINDS.get(kind, kind)
        self._components: dict[str, Component] = {}
        self.notes: list[str] = []  # e.g. plugins that failed to load, shown with unknown names

    def add(self, cls: type, name: str, owner: str) -> Component:
        """Register ``cls`` as ``name``; a name already taken is an error naming both owners."""
        if not isinstance(name, str) or not re.fullmatch(r"[a-z0-9][a-z0-9._-]*", name):
            raise TunekitError(
                f"plugin {owner!r}: {self.label} name {name!r} is not valid; use lower-case letters, digits, '-', '_' or '.'"
            )
        if not inspect.isclass(cls):
            raise TunekitError(f"plugin {owner!r}: {self.label} {name!r} must be registered as a class, got {cls!r}")
        if name in self._components:
            first = self._components[name]
            raise DuplicateComponentError(
                f"{self.label} {name!r} is registered twice: by {first.owner!r} ({first.cls.__module__}."
                f"{first.cls.__qualname__}) and by {owner!r} ({cls.__module__}.{cls.__qualname__}); "
                "rename one of them or uninstall one of the plugins"
            )
        component = Component(self.kind, name, cls, params_model(cls), owner)
        self._components[name] = component
        return component

    def get(self, name: str) -> Component:
        try:
            return self._components[name]
        except KeyError:
            note = "".join(f" Note: {n}" for n in self.notes)
            raise UnknownComponentError(self.label, name, self._components, note) from None

    def __contains__(self, name: str) -> bool:
        return name in self._components

    def __iter__(self):
        return iter(sorted(self._components.values(), key=lambda c: c.name))

    def __len__(self) -> int:
        return len(self._components)

    def names(self) -> list[str]:
        return sorted(self._components)
