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

A component may be registered lazily, by the ``"module:Class"`` path of its class, with its
declared parameter model beside it (``register("pkg.models:Cavity", "cavity", params=CavityParams)``):
the class's module is then imported only when the component is built (or its class asked for), so
``tunekit list``, ``tunekit validate --no-build`` and ``tunekit schema`` never import what the
implementation needs (torch) when the parameter model lives in a module that does not. Its
description is the class docstring's first paragraph, read from the module's source without
importing it; checks of how parameters fit together (``check_params``) then live on the model.

Parameters named in ``RUNTIME_PARAMETERS`` (the torch device) are supplied by the runner, never by
the recipe.
"""

from __future__ import annotations

import inspect
import re
import typing
from typing import Any, ClassVar, TypeVar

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


class Component:
    """A registered component class.

    Attributes:
        kind: registry it lives in (``filter``, ``reward``, ...).
        name: the ``kind = "..."`` value a recipe uses.
        owner: plugin that registered it (distribution name, or ``tunekit`` for built-ins).
        target: ``"module:Class"``, where the class lives.
    """

    def __init__(self, kind: str, name: str, owner: str, *, cls: type | None = None, target: str | None = None,
                 params: type[BaseModel] | str | None = None):
        if (cls is None) == (target is None):
            raise ValueError("give a component's class or its 'module:Class' target, not both or neither")
        self.kind, self.name, self.owner = kind, name, owner
        self.target = target or f"{cls.__module__}:{cls.__qualname__}"
        self._cls = cls
        # the model given at lazy registration, or its "module:Model" path until first asked for (None: the class's own)
        self._declared = params
        self._params = (params if not isinstance(params, str) else None) if params is not None else (
            params_model(cls) if cls is not None else None)

    @property
    def declared(self) -> type[BaseModel] | None:
        """The parameter model given at registration (its module imported on first use), else None."""
        if isinstance(self._declared, str):
            model = _import_target(self._declared, f"{self.owner!r}'s {KINDS.get(self.kind, self.kind)} {self.name!r} "
                                                   "parameter model")
            if not (inspect.isclass(model) and issubclass(model, BaseModel)) or model.model_config.get("extra") != "forbid":
                raise TunekitError(f"plugin {self.owner!r}: {self.kind} {self.name!r}: params {self._declared!r} must be "
                                   f"a tunekit.registry.ComponentParams subclass, got {model!r}")
            self._declared = model
        return self._declared

    def __repr__(self) -> str:
        return f"Component({self.kind!r}, {self.name!r}, {self.target!r}, owner={self.owner!r})"

    @property
    def loaded(self) -> bool:
        """Whether the class has been imported (a lazily registered one is, once built)."""
        return self._cls is not None

    @property
    def cls(self) -> type:
        """The class, its module imported on first use."""
        if self._cls is None:
            cls = _import_target(self.target, f"{self.owner!r}'s {KINDS.get(self.kind, self.kind)} {self.name!r}")
            declared = self.declared
            if declared is not None:
                own = params_model(cls)
                if own is not declared:
                    raise TunekitError(
                        f"plugin {self.owner!r}: {self.kind} {self.name!r} was registered with params="
                        f"{declared.__qualname__}, but {self.target} takes {own.__qualname__}; set "
                        f"{cls.__qualname__}.Params = {declared.__qualname__} so the recipe is validated by the "
                        "model the class is built with")
                check = getattr(cls, "check_params", None)
                if check is not None and check != getattr(declared, "check_params", None):
                    raise TunekitError(
                        f"plugin {self.owner!r}: {self.target} has check_params, which a lazily registered component "
                        f"keeps on its params model ({declared.__qualname__}.check_params) so that validation "
                        "runs it without importing the class")
            self._cls = cls
        return self._cls

    @property
    def params(self) -> type[BaseModel]:
        """The pydantic model of its recipe parameters (a lazy one without a declared model imports the class)."""
        if self._params is None:
            self._params = self.declared or params_model(self.cls)
        return self._params

    def check_params(self, params: BaseModel) -> list[str]:
        """Problems with how ``params`` fit together (``check_params`` of the model, else of the class)."""
        check = getattr(self.params, "check_params", None)
        if check is None and self._declared is None:
            check = getattr(self.cls, "check_params", None)
        return list(check(params) or []) if callable(check) else []

    @property
    def description(self) -> str:
        """The first paragraph of the class docstring (read from source for a class not yet imported)."""
        doc = inspect.getdoc(self._cls) if self._cls is not None else _source_docstring(self.target)
        if doc is None:
            doc = inspect.getdoc(self.cls)
        return (doc or "").strip().split("\n\n")[0].replace("\n", " ")

    def build(self, params: BaseModel | dict[str, Any], **runtime: Any):
        """Instantiate with validated ``params`` plus the runtime arguments the class accepts."""
        if isinstance(params, dict):
            params = self.params(**params)
        kwargs = {k: getattr(params, k) for k in type(params).model_fields}
        accepted = inspect.signature(self.cls.__init__).parameters
        kwargs.update({k: v for k, v in runtime.items() if k in accepted})
        return self.cls(**kwargs)


_TARGET = re.compile(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*")


def _import_target(target: str, what: str) -> type:
    import importlib

    module_name, _, qualname = target.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except ImportError as exc:
        raise TunekitError(f"{what}: its module {module_name!r} does not import ({type(exc).__name__}: {exc})") from exc
    except AttributeError:
        raise TunekitError(f"{what}: module {module_name!r} has no {qualname!r} (registered as {target!r})") from None
    if not inspect.isclass(obj):
        raise TunekitError(f"{what}: {target!r} is not a class, got {obj!r}")
    return obj


_DOCSTRINGS: dict[str, str | None] = {}

# a comment or a string literal, skipped whole by the scans of ``_class_block`` (a ``class`` line or a
# newline inside a string is not one of the module's)
_STRING = "|".join((r'"""[^"\\]*(?:(?:\\[\s\S]|"(?!""))[^"\\]*)*"""', r"'''[^'\\]*(?:(?:\\[\s\S]|'(?!''))[^'\\]*)*'''",
                     r'"[^"\\\n]*(?:\\[\s\S][^"\\\n]*)*"', r"'[^'\\\n]*(?:\\[\s\S][^'\\\n]*)*'"))
_NEWLINE = re.compile(rf"#[^\n]*|{_STRING}|(?P<newline>\n)")


def _source_docstring(target: str) -> str | None:
    """The docstring of the class ``target`` from its module's source, not importing the module (None if not found)."""
    if target not in _DOCSTRINGS:
        import ast
        import importlib.util

        module_name, _, qualname = target.partition(":")
        doc = None
        try:
            spec = importlib.util.find_spec(module_name)
            origin = spec.origin if spec is not None else None
            if origin and origin.endswith(".py"):
                with open(origin, encoding="utf-8") as handle:
                    source = handle.read()
                node: Any = _class_block(source, qualname)
                if node is None:  # not found by the scan (a nested class, an unusual layout): parse it all
                    node = ast.parse(source)
                    for part in qualname.split("."):
                        node = next(n for n in node.body if isinstance(n, ast.ClassDef) and n.name == part)
                doc = ast.get_docstring(node)
        except (ImportError, OSError, SyntaxError, StopIteration, ValueError):
            doc = None
        _DOCSTRINGS[target] = doc
    return _DOCSTRINGS[target]


def _class_block(source: str, name: str, max_lines: int = 200):
    """The first top-level ``class name`` statement parsed from its opening lines alone, else None.

    Parsing a whole module costs milliseconds (``tunekit schema`` reads the docstring of every
    component). The class is the first line ``class name`` outside comments and strings; the lines
    from it are parsed up to each next newline outside strings until they parse: the class then
    holds its first statement whole (a cut within a statement does not parse), so its docstring is
    the full parse's. None when there is no such line or nothing parses within ``max_lines``.
    """
    import ast

    heading = re.compile(rf"#[^\n]*|{_STRING}|^(?P<heading>class[ \t]+{re.escape(name)}\b)", re.M)
    start = next((m.start() for m in heading.finditer(source) if m.group("heading")), None)
    if start is None:
        return None
    newlines = (m.end() for m in _NEWLINE.finditer(source, start) if m.group("newline"))
    for cut, _ in zip(newlines, range(max_lines)):
        try:
            node = ast.parse(source[start:cut]).body[0]
        except SyntaxError:
            continue
        return node if isinstance(node, ast.ClassDef) and node.name == name else None
    return None


# inf and NaN are refused (a learning rate, a weight, a limit at inf switches a check off); a
# parameter where inf means something (q_unloaded: lossless) says Field(allow_inf_nan=True).
# defer_build: a model builds its validator when it first validates, not when its module is imported
# (`tunekit list` and `tunekit schema` read model_fields only; validate builds the models a recipe uses).
PARAMS_CONFIG = ConfigDict(extra="forbid", arbitrary_types_allowed=True, protected_namespaces=(), allow_inf_nan=False,
                           defer_build=True)


class ComponentParams(BaseModel):
    """Base of a component's declared parameter model: unknown keys, inf and NaN are refused.

    Subclass it, one field per recipe parameter, each with a description (and constraints); set it
    as the component's ``Params`` attribute. A subclass of another component's model inherits its
    fields and redeclares only those whose default it changes.
    """

    model_config = PARAMS_CONFIG

    renamed: ClassVar[dict[str, str]] = {}
    """Keys this component took before (old -> new). A recipe that writes an old key is refused with
    the new name (``renamed_key_message``); a run folder's saved recipe is read with its keys renamed
    (``rename_keys``), so runs trained before a rename still load."""


def renamed_key_message(model: type[BaseModel], key: str, dotted: str) -> str | None:
    """``"renamed to ..."`` for a key the model took under another name, else None."""
    new = getattr(model, "renamed", {}).get(key)
    if new is None:
        return None
    return (f"renamed: write {dotted.rpartition('.')[0]}.{new} (the same value; tunekit's agents now share "
            f"one name for each parameter); {key} is no longer read")


def rename_keys(model: type[BaseModel], table: dict[str, Any]) -> dict[str, Any]:
    """``table`` with its old keys under their new names (a key given under both keeps the new one)."""
    renamed = getattr(model, "renamed", {})
    out = {k: v for k, v in table.items() if k not in renamed}
    for old, new in renamed.items():
        if old in table and new not in table:
            out[new] = table[old]
    return out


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
            renamed = renamed_key_message(model, str(error["loc"][-1]), key) if len(error["loc"]) == 1 else None
            problems.append(f"{key}{got}: {renamed if error['type'] == 'extra_forbidden' and renamed else error['msg']}")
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

    def add(self, cls: type | str, name: str, owner: str, params: type[BaseModel] | str | None = None) -> Component:
        """Register ``cls`` as ``name``; a name already taken is an error naming both owners.

        ``cls`` is the class, or ``"module:Class"`` to import it only when it is built; ``params`` is
        then its declared parameter model, or that model's ``"module:Model"`` path, imported when the
        parameters are first read (without it, asking for the parameters imports the class).
        """
        if not isinstance(name, str) or not re.fullmatch(r"[a-z0-9][a-z0-9._-]*", name):
            raise TunekitError(
                f"plugin {owner!r}: {self.label} name {name!r} is not valid; use lower-case letters, digits, '-', '_' or '.'"
            )
        if isinstance(cls, str):
            if not _TARGET.fullmatch(cls):
                raise TunekitError(f"plugin {owner!r}: {self.label} {name!r} is registered as {cls!r}, which is not a "
                                   "class or a 'module:Class' path (e.g. 'my_plugin.models:Cavity')")
        elif not inspect.isclass(cls):
            raise TunekitError(f"plugin {owner!r}: {self.label} {name!r} must be registered as a class, got {cls!r}")
        if params is not None:
            if isinstance(cls, str) and isinstance(params, str):
                if not _TARGET.fullmatch(params):
                    raise TunekitError(f"plugin {owner!r}: {self.label} {name!r}: params {params!r} is not a parameter "
                                       "model or a 'module:Model' path (e.g. 'my_plugin.params:CavityParams')")
            elif isinstance(cls, str):
                if not (inspect.isclass(params) and issubclass(params, BaseModel)) or params.model_config.get("extra") != "forbid":
                    raise TunekitError(f"plugin {owner!r}: {self.label} {name!r}: params must be a "
                                       f"tunekit.registry.ComponentParams subclass, got {params!r}")
            else:
                raise TunekitError(f"plugin {owner!r}: {self.label} {name!r}: params= goes with a 'module:Class' "
                                   "registration; a class registered directly declares its model as its Params attribute")
        target = cls if isinstance(cls, str) else f"{cls.__module__}:{cls.__qualname__}"
        if name in self._components:
            first = self._components[name]
            raise DuplicateComponentError(
                f"{self.label} {name!r} is registered twice: by {first.owner!r} ({first.target.replace(':', '.')}) "
                f"and by {owner!r} ({target.replace(':', '.')}); rename one of them or uninstall one of the plugins"
            )
        if isinstance(cls, str):
            component = Component(self.kind, name, owner, target=cls, params=params)
        else:
            component = Component(self.kind, name, owner, cls=cls)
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
