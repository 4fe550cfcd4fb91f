"""Registries of component classes, one per component kind.

A component is a plain class; its typed constructor parameters *are* its recipe parameters. The
registry derives a pydantic model from the signature (``extra="forbid"``, defaults kept, argument
descriptions read from the Google-style ``Args:`` section of the class docstring), so a recipe table
``[filter] kind = "coupling-matrix" ...`` maps onto the constructor one to one.

Parameters named in ``RUNTIME_PARAMETERS`` (the torch device) are supplied by the runner, never by
the recipe.
"""

from __future__ import annotations

import inspect
import re
import typing
from dataclasses import dataclass
from typing import Any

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


def argument_descriptions(cls: type) -> dict[str, str]:
    """``{argument: description}`` from the ``Args:`` section of a Google-style docstring."""
    doc = inspect.getdoc(cls) or ""
    match = re.search(r"^Args:\s*\n(.*?)(?:\n\S|\Z)", doc, flags=re.S | re.M)
    if not match:
        return {}
    out: dict[str, str] = {}
    current = None
    for line in match.group(1).splitlines():
        head = re.match(r"^\s{2,4}(\w+)(?:\s*\([^)]*\))?:\s*(.*)$", line)
        if head:
            current = head.group(1)
            out[current] = head.group(2).strip()
        elif current and line.strip():
            out[current] += " " + line.strip()
    return out


def params_model(cls: type) -> type[BaseModel]:
    """A pydantic model of the constructor parameters of ``cls`` (runtime parameters excluded)."""
    signature = inspect.signature(cls.__init__)
    try:
        hints = typing.get_type_hints(cls.__init__, include_extras=True)
    except Exception as exc:
        raise TunekitError(f"component {cls.__qualname__}: its constructor annotations do not resolve ({exc})") from exc
    descriptions = argument_descriptions(cls)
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
        fields[name] = (hints[name], pydantic.Field(default, description=descriptions.get(name)))
    return pydantic.create_model(
        f"{cls.__name__}Params",
        # inf and NaN are refused (a learning rate, a weight, a limit at inf switches a check off); a
        # parameter where inf means something (q_unloaded: lossless) says Field(allow_inf_nan=True).
        __config__=ConfigDict(extra="forbid", arbitrary_types_allowed=True, protected_namespaces=(), allow_inf_nan=False),
        **fields,
    )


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
