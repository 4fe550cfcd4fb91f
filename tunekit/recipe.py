"""Recipes: TOML files that compose components into an experiment.

A recipe has top-level scalars (``seed``, ``name``, ``device``, ``description``, ``extends``) and
tables. Component tables carry ``kind`` (a registered name) and that component's parameters::

    seed = 1
    [filter]
    kind = "coupling-matrix"
    preset = "paper-4"
    [reward.direction]          # named reward terms; kind defaults to the table name
    kind = "direction"
    weight = 10

A recipe without an ``[observation]`` table observes ``DEFAULT_OBSERVATION`` (the paper's PCA
features), one without reward tables is rewarded by ``DEFAULT_REWARDS`` (the paper's goal + limit +
10 x direction); both are validated and resolved like tables the file has, so the resolved recipe a
run folder keeps holds every parameter that shaped the run.

``extends = "base.toml"`` starts from another recipe (a path relative to the extending file, or
``"tunekit:agents/td3.toml"``, a built-in recipe shipped with the package; tables merge key by key; a table whose
``kind`` changes is replaced whole; ``reward.<name> = false`` drops an inherited reward term).
Dotted ``key=value`` overrides (values in TOML syntax, bare words taken as strings) are applied
last and validated like the file. Validation collects every problem with its dotted path and
line before anything is built. A recipe never names code: components come only from plugins.
"""

from __future__ import annotations

import copy
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pydantic
from pydantic import BaseModel, ConfigDict, Field, field_validator

from tunekit.errors import ParameterProblems, RecipeError, TunekitError, closest, unknown_name_message
from tunekit.limits import MAX_DEPTH, MAX_EXTENDS, MAX_LIST_ITEMS, MAX_RECIPE_BYTES, describe_bytes
from tunekit.safety import SLUG_RULE, is_slug as _is_slug
from tunekit.settings import (DEVICE_PATTERN, DEVICE_RULE, DiagnosisSettings, EnvSettings, EvalSettings,  # noqa: F401
                              TrainSettings, TransferSettings, TuneSettings, held_out_problem)
from tunekit.registry import Component, rename_keys, renamed_key_message

COMPONENT_TABLES = ("filter", "observation", "agent", "transfer", "hardware")
SETTINGS_TABLES: dict[str, type[BaseModel]] = {
    "env": EnvSettings, "train": TrainSettings, "eval": EvalSettings, "tune": TuneSettings,
    "diagnosis": DiagnosisSettings,
}
OPTIONAL_TABLES = ("tune", "diagnosis")  # absent unless the recipe has them
# Component tables that also hold settings of the procedure around the component, the way a reward
# term's table holds its weight: keys that are fields of the settings model are validated by it and
# stored in ``Recipe.settings[table]``; the other keys are the component's parameters.
COMPONENT_SETTINGS: dict[str, type[BaseModel]] = {"transfer": TransferSettings}
SCALARS: dict[str, type] = {"seed": int, "name": str, "device": str, "description": str, "extends": str}
TABLES = (*COMPONENT_TABLES, "reward", *SETTINGS_TABLES)

#: the observation of a recipe without an [observation] table: the paper's 20 PCA features
DEFAULT_OBSERVATION: dict[str, Any] = {"kind": "pca"}
#: the reward of a recipe without reward tables, the paper's r = 1 * r_goal + 1 * r_limit + 10 * r_direction
DEFAULT_REWARDS: dict[str, dict[str, Any]] = {
    "goal": {"kind": "goal", "weight": 1.0},
    "limit": {"kind": "limit", "weight": 1.0},
    "direction": {"kind": "direction", "weight": 10.0},
}


class RewardWeight(BaseModel):
    """The key a reward term's table holds besides the term's parameters: its weight in the sum."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    weight: float = Field(1.0, description="the term's weight in the reward sum (a finite number)")

    @field_validator("weight", mode="before")
    @classmethod
    def _a_number(cls, value: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError("must be a number (a finite integer or float)")
        return value


@dataclass
class ComponentTable:
    """A validated component table: which class, with which parameters.

    Attributes:
        path: dotted table path (``filter``, ``reward.direction``).
        component: the registered component.
        params: its validated parameter model.
        weight: the reward weight (reward terms only).
    """

    path: str
    component: Component
    params: BaseModel
    weight: float | None = None
    located: Any = field(default=None, repr=False, compare=False)
    """``(file, locate)`` of the recipe it came from, so that problems found at build name their line."""

    def build(self, **runtime: Any):
        """Instantiate the component; runtime arguments (``device``) go where the class takes them.

        Raises:
            RecipeError: the component found its parameters do not fit together (``ParameterProblems``),
                each problem named by its recipe key and line, as validation names them.
        """
        try:
            return self.component.build(self.params, **runtime)
        except ParameterProblems as exc:
            if self.located is None:
                raise
            source, locate = self.located
            problems = []
            for message in exc.problems:
                key, text = component_problem(message, self.path.split(".")[0], self.path)
                where = locate(key)
                problems.append(f"{key}{f' ({where})' if where else ''}: {text}")
            raise RecipeError(problems, source) from None

    def resolved(self) -> dict[str, Any]:
        table: dict[str, Any] = {"kind": self.component.name}
        if self.weight is not None:
            table["weight"] = self.weight
        table.update(self.params.model_dump(mode="json"))
        return table


@dataclass
class Recipe:
    """A validated recipe.

    Attributes:
        name: recipe name (``name`` key, or the file stem).
        path: the file it came from (None when built from a dict).
        seed: master seed of the experiment.
        device: torch device string.
        components: validated component tables by dotted path (``filter``, ``reward.goal``, ...).
        settings: validated ``[env]``, ``[train]``, ``[eval]`` tables.
        overrides: the command-line overrides applied.
        data: the merged raw tables (after ``extends`` and overrides), before defaults.
    """

    name: str
    path: Path | None
    seed: int
    device: str
    components: dict[str, ComponentTable]
    settings: dict[str, BaseModel]
    overrides: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    @property
    def rewards(self) -> dict[str, ComponentTable]:
        """Reward terms by name, in recipe order."""
        return {p.split(".", 1)[1]: c for p, c in self.components.items() if p.startswith("reward.")}

    def has(self, table: str) -> bool:
        return table in self.components

    def component(self, table: str) -> ComponentTable:
        try:
            return self.components[table]
        except KeyError:
            where = f" {self.path}" if self.path else ""
            raise TunekitError(f"recipe{where} has no [{table}] table, which this command needs") from None

    def build(self, table: str, **runtime: Any):
        return self.component(table).build(**runtime)

    @property
    def env(self) -> EnvSettings:
        return self.settings["env"]  # type: ignore[return-value]

    @property
    def train(self) -> TrainSettings:
        return self.settings["train"]  # type: ignore[return-value]

    @property
    def eval(self) -> EvalSettings:
        return self.settings["eval"]  # type: ignore[return-value]

    def resolved(self) -> dict[str, Any]:
        """The fully resolved recipe (defaults filled in), as plain data ready for TOML."""
        out: dict[str, Any] = {"name": self.name, "seed": self.seed, "device": self.device}
        if self.description:
            out["description"] = self.description
        rewards: dict[str, Any] = {}
        for path, spec in self.components.items():
            if path.startswith("reward."):
                rewards[path.split(".", 1)[1]] = spec.resolved()
            else:
                out[path] = spec.resolved()
        if rewards:
            out["reward"] = rewards
        for table, settings in self.settings.items():
            if table in COMPONENT_SETTINGS and isinstance(out.get(table), dict):
                out[table].update(settings.model_dump(mode="json"))
            else:
                out[table] = settings.model_dump(mode="json")
        return _drop_none(out)

    def to_toml(self) -> str:
        import tomli_w

        header = f"# resolved recipe {self.name!r}; run it again with: tunekit run recipe.toml\n"
        return header + tomli_w.dumps(self.resolved())


# ---------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------


class _Source:
    """Where each dotted key was last set: ``file line N`` or ``override 'k=v'``."""

    def __init__(self):
        self.where: dict[str, str] = {}

    def locate(self, path: str) -> str:
        parts = path.split(".")
        while parts:
            hit = self.where.get(".".join(parts))
            if hit:
                return hit
            parts.pop()
        return ""


def load_recipe(path: str | Path, overrides: list[str] | tuple[str, ...] = (), plugins=None, *,
                saved: bool = False) -> Recipe:
    """Read, merge (``extends``), override and validate a recipe file.

    ``saved``: the file is a run folder's ``recipe.toml``, written by an earlier tunekit; keys a
    component has since renamed (``ComponentParams.renamed``) are read under their new names.

    Raises:
        RecipeError: with every problem found, each naming its dotted path and line.
    """
    path = Path(path)
    source = _Source()
    data = _read_chain(path, source, [])
    problems: list[str] = []
    data = apply_overrides(data, overrides, source, problems)
    return validate(data, path=path, source=source, overrides=list(overrides), plugins=plugins, problems=problems,
                    saved=saved)


def recipe_from_dict(data: dict[str, Any], overrides: list[str] | tuple[str, ...] = (), plugins=None) -> Recipe:
    """Validate a recipe given as a dict (e.g. built in Python)."""
    source = _Source()
    problems: list[str] = []
    data = apply_overrides(copy.deepcopy(data), overrides, source, problems)
    return validate(data, path=None, source=source, overrides=list(overrides), plugins=plugins, problems=problems)


def _read_chain(path: Path, source: _Source, chain: list[Path]) -> dict[str, Any]:
    if len(chain) > MAX_EXTENDS:
        files = [*map(str, chain), str(path)]
        shown = files if len(files) <= 8 else [*files[:3], f"... ({len(files) - 6} more)", *files[-3:]]
        raise RecipeError([f"'extends' chain is more than {MAX_EXTENDS} files deep: {' -> '.join(shown)}; a recipe may "
                           f"extend at most {MAX_EXTENDS} files in a row: merge some of them"], str(chain[0]))
    resolved = path.resolve()
    if resolved in chain:
        cycle = " -> ".join(str(p) for p in [*chain, resolved])
        raise RecipeError([f"'extends' forms a cycle: {cycle}; a recipe cannot extend itself"], str(chain[0]))
    if not path.is_file():
        if chain:
            raise RecipeError([f"'extends' names {str(path)!r}, which does not exist (paths are relative to the extending file)"], str(chain[-1]))
        raise RecipeError([f"file {str(path)!r} does not exist" + (" (it is a folder)" if path.is_dir() else "")])
    try:
        size = path.stat().st_size
        if size > MAX_RECIPE_BYTES:
            raise RecipeError([f"the file holds {describe_bytes(size)}, more than the {describe_bytes(MAX_RECIPE_BYTES)} a "
                               "recipe may have (tunekit.limits.MAX_RECIPE_BYTES); is it a recipe?"], str(path))
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        line = path.read_bytes()[: exc.start].count(b"\n") + 1
        raise RecipeError([f"line {line}: byte {exc.object[exc.start:exc.start + 1]!r} is not UTF-8 text; a recipe is a "
                           "UTF-8 TOML file (is this a binary file, or saved in another encoding?)"], str(path)) from None
    except OSError as exc:
        raise RecipeError([f"cannot be read ({exc.strerror or exc})"], str(path)) from None
    if "\x00" in text:
        raise RecipeError([f"line {text[: text.index(chr(0))].count(chr(10)) + 1}: a NUL byte; a recipe is a TOML text file, "
                           "not a binary one"], str(path))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RecipeError([f"TOML syntax error: {exc}; fix the line and column named"], str(path)) from None
    except RecursionError:
        raise RecipeError([f"tables or arrays nested too deeply for a recipe (at most {MAX_DEPTH} levels)"], str(path)) from None
    if _depth(data) > MAX_DEPTH:
        raise RecipeError([f"tables or arrays nested more than {MAX_DEPTH} levels deep; no recipe key needs that"], str(path))
    own = _Source()
    _locate_lines(text, path.name, own)
    extends = data.pop("extends", None)
    if extends is not None:
        if not isinstance(extends, str) or "\x00" in extends:
            raise RecipeError([f"'extends' must be a file name (a string without NUL bytes), got {extends!r}"], str(path))
        base = _read_chain(_extended_path(path, extends), source, [*chain, resolved])
        data = _merge(base, data, source, own)
    else:
        source.where.update(own.where)
    return data


def _depth(value: Any, limit: int = MAX_DEPTH + 1) -> int:
    """Nesting depth of tables and arrays, counted up to ``limit``."""
    if limit <= 0 or not isinstance(value, dict | list):
        return 0
    children = value.values() if isinstance(value, dict) else value
    return 1 + max((_depth(child, limit - 1) for child in children), default=0)


BUILTIN_RECIPE_PREFIX = "tunekit:"


def builtin_recipes_dir() -> Path:
    """The recipes shipped with tunekit (``tunekit/recipes``, the repository's ``recipes/``)."""
    return Path(__file__).resolve().parent / "recipes"


def _extended_path(path: Path, extends: str) -> Path:
    if not extends.startswith(BUILTIN_RECIPE_PREFIX):
        return path.parent / extends
    name = extends[len(BUILTIN_RECIPE_PREFIX):]
    folder = builtin_recipes_dir()
    if Path(name).is_absolute() or ".." in Path(name).parts:
        raise RecipeError([f"'extends' = {extends!r}: a {BUILTIN_RECIPE_PREFIX} recipe is named by its path inside tunekit's "
                           f"recipes folder, without a leading '/' or '..' (e.g. {BUILTIN_RECIPE_PREFIX}agents/td3.toml); "
                           f"a file of your own is extended by its path without {BUILTIN_RECIPE_PREFIX!r}. Built-in recipes: "
                           f"{_builtin_recipe_names(folder)}"], str(path))
    target = folder / name
    if not target.is_file() or not target.resolve().is_relative_to(folder.resolve()):
        raise RecipeError([f"'extends' names the built-in recipe {name!r}, which tunekit does not ship; built-in "
                           f"recipes: {_builtin_recipe_names(folder)}"], str(path))
    return target


def _builtin_recipe_names(folder: Path) -> str:
    return ", ".join(sorted(BUILTIN_RECIPE_PREFIX + str(p.relative_to(folder)) for p in folder.rglob("*.toml")))


def _merge(base: dict[str, Any], child: dict[str, Any], source: _Source, own: _Source) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in child.items():
        if key == "reward" and isinstance(value, dict) and isinstance(out.get("reward"), dict):
            rewards = out["reward"]
            for term, table in value.items():
                if table is False:
                    rewards.pop(term, None)
                elif isinstance(table, dict) and isinstance(rewards.get(term), dict) and table.get("kind", rewards[term].get("kind")) == rewards[term].get("kind"):
                    rewards[term].update(table)
                else:
                    rewards[term] = table
        elif isinstance(value, dict) and isinstance(out.get(key), dict) and value.get("kind", out[key].get("kind")) == out[key].get("kind"):
            out[key].update(value)
        else:
            out[key] = value
    for key, where in own.where.items():
        source.where[key] = where
    return out


_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\"'. ]+?)\s*=")


def _locate_lines(text: str, filename: str, source: _Source) -> None:
    table = ""
    for number, line in enumerate(text.splitlines(), start=1):
        header = _HEADER.match(line)
        if header:
            table = _dotted(header.group(1))
            source.where.setdefault(table, f"{filename} line {number}")
            continue
        key = _KEY.match(line)
        if key:
            dotted = _dotted(key.group(1))
            full = f"{table}.{dotted}" if table else dotted
            source.where[full] = f"{filename} line {number}"


def _dotted(raw: str) -> str:
    return ".".join(part.strip().strip("\"'") for part in raw.split("."))


def apply_overrides(data: dict[str, Any], overrides, source: _Source, problems: list[str]) -> dict[str, Any]:
    """Apply ``a.b.c=value`` overrides in place (values parsed as TOML, else taken as strings)."""
    for override in overrides:
        key, sep, raw = override.partition("=")
        key = key.strip()
        if not sep or not key or not re.fullmatch(r"[A-Za-z0-9_\-]+(\.[A-Za-z0-9_\-]+)*", key):
            problems.append(f"override {override!r} is not of the form dotted.key=value (e.g. agent.actor_learning_rate=1e-4)")
            continue
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        except RecursionError:
            value = None
        if value is None or _depth(value) > MAX_DEPTH:
            problems.append(f"override {override!r}: its value is nested more than {MAX_DEPTH} levels deep")
            continue
        if isinstance(value, str) and "\x00" in value:
            problems.append(f"override {key!r}: its value holds a NUL byte")
            continue
        parts = key.split(".")
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                problems.append(f"override {override!r}: {'.'.join(parts[: i + 1])} is a value, not a table")
                break
            node = child
        else:
            node[parts[-1]] = value
            source.where[key] = f"override {override!r}"
    return data


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------


def validate(
    data: dict[str, Any],
    path: Path | None = None,
    source: _Source | None = None,
    overrides: list[str] | None = None,
    plugins=None,
    problems: list[str] | None = None,
    saved: bool = False,
) -> Recipe:
    """Validate merged recipe data; every problem is reported at once in one RecipeError (``saved``: see
    ``load_recipe``)."""
    from tunekit.plugins import get_plugins

    plugins = plugins or get_plugins()
    source = source or _Source()
    problems = list(problems or [])

    def problem(dotted: str, message: str) -> None:
        where = source.locate(dotted)
        problems.append(f"{dotted}{f' ({where})' if where else ''}: {message}")

    data = dict(data)
    data.pop("extends", None)
    _check_top_level(data, problem)
    device = data.get("device", "cpu")
    long_lists = _long_lists(data)
    for dotted, length in long_lists:
        problem(dotted, f"a list of {length:,} items, more than the {MAX_LIST_ITEMS:,} a recipe list may hold "
                        "(tunekit.limits.MAX_LIST_ITEMS)")
    if long_lists:  # refused before any model validates (or an agent builds) 10^6 layers
        raise RecipeError(problems, str(path) if path else None)

    components: dict[str, ComponentTable] = {}
    settings: dict[str, BaseModel] = {}
    tables = {**data}
    tables.setdefault("observation", DEFAULT_OBSERVATION)
    if not tables.get("reward"):
        tables["reward"] = DEFAULT_REWARDS
    _validate_component_tables(tables, plugins, problem, saved, components, settings)
    _validate_reward_tables(tables.get("reward"), plugins, problem, saved, components)
    _validate_settings_tables(data, problem, settings)
    _check_across_tables(data, components, settings, problem)
    for spec in components.values():
        spec.located = (str(path) if path else None, source.locate)
    if problems:
        raise RecipeError(problems, str(path) if path else None)
    # A file stem is only a default: characters a folder name should not hold become '-'.
    name = data.get("name") or (re.sub(r"[^A-Za-z0-9._-]", "-", path.stem).lstrip(".-_")[:100] or "recipe" if path else "recipe")
    return Recipe(
        name=name,
        path=path,
        seed=data.get("seed", 0),
        device=device,
        components=components,
        settings=settings,
        overrides=list(overrides or []),
        data=data,
        description=data.get("description", ""),
    )


def _check_top_level(data: dict[str, Any], problem) -> None:
    """The top-level keys: known tables and scalars of the right type, a torch device."""
    for key, value in data.items():
        if key in SCALARS:
            expected = SCALARS[key]
            if not isinstance(value, expected) or (expected is int and isinstance(value, bool)):
                problem(key, f"must be {'an integer' if expected is int else 'a string'}, got {value!r}")
        elif key not in TABLES:
            kind = "table" if isinstance(value, dict) else "key"
            suggestion = closest(key, [*TABLES, *SCALARS])
            hint = f"; did you mean {suggestion!r}?" if suggestion else ""
            problem(key, f"unknown {kind} {key!r}{hint} Valid tables: {', '.join(TABLES)}; valid top-level keys: "
                         f"{', '.join(SCALARS)}")
        elif not isinstance(value, dict):
            problem(key, f"must be a table ([{key}]), got {value!r}")
    device = data.get("device", "cpu")
    if isinstance(device, str) and not DEVICE_PATTERN.match(device):
        problem("device", f"{device!r} is not a torch device; {DEVICE_RULE}")


def _validate_component_tables(tables: dict[str, Any], plugins, problem, saved: bool,
                               components: dict[str, ComponentTable], settings: dict[str, BaseModel]) -> None:
    """``[filter]``, ``[observation]``, ``[agent]``, ...: each table's settings keys and its component."""
    for table in COMPONENT_TABLES:
        if not isinstance(tables.get(table), dict):
            continue
        raw, also = dict(tables[table]), []
        if table in COMPONENT_SETTINGS:
            model = COMPONENT_SETTINGS[table]
            also = list(model.model_fields)
            parsed = _validate_model(model, {k: raw.pop(k) for k in also if k in raw}, table, problem)
            if parsed is not None:
                settings[table] = parsed
        spec = validate_component(table, table, raw, plugins, problem, also, saved=saved)
        if spec:
            components[table] = spec


def _validate_reward_tables(rewards: Any, plugins, problem, saved: bool,
                            components: dict[str, ComponentTable]) -> None:
    """``[reward.<name>]``: each term's weight and component (``kind`` defaults to the table's name)."""
    if not isinstance(rewards, dict):
        return
    for term, table in rewards.items():
        dotted = f"reward.{term}"
        if not isinstance(table, dict):
            problem(dotted, f"must be a table ([reward.{term}] with kind and weight), got {table!r}")
            continue
        table = dict(table)
        weight = _validate_model(RewardWeight, {k: table.pop(k) for k in RewardWeight.model_fields if k in table},
                                 dotted, problem)
        table.setdefault("kind", term)
        spec = validate_component("reward", dotted, table, plugins, problem, list(RewardWeight.model_fields),
                                  saved=saved)
        if spec and weight is not None:
            spec.weight = weight.weight
            components[dotted] = spec


def _validate_settings_tables(data: dict[str, Any], problem, settings: dict[str, BaseModel]) -> None:
    """``[env]``, ``[train]``, ``[eval]``, ...: defaults for a required table the recipe leaves out."""
    for table, model in SETTINGS_TABLES.items():
        if table in OPTIONAL_TABLES and table not in data:
            continue
        raw = data.get(table, {})
        if isinstance(raw, dict):
            parsed = _validate_model(model, raw, table, problem)
            if parsed is not None:
                settings[table] = parsed
            elif table not in OPTIONAL_TABLES:
                settings[table] = model()


def _check_across_tables(data: dict[str, Any], components: dict[str, ComponentTable],
                         settings: dict[str, BaseModel], problem) -> None:
    """What no single table can check: held-out test units, the tune space's keys, the run name."""
    if isinstance(settings.get("env"), EnvSettings) and isinstance(settings.get("eval"), EvalSettings):
        message = held_out_problem(settings["env"], settings["eval"])
        if message:
            problem("eval.unit_seeds", message)
    tune = settings.get("tune")
    if isinstance(tune, TuneSettings):
        for key in tune.space:
            message = field_problem(key, components, settings, data)
            if message:
                problem(f"tune.space.{key}", message)
    if isinstance(data.get("name"), str) and not _is_slug(data["name"]):
        problem("name", f"{data['name']!r} is not a valid name: use {SLUG_RULE} (it names the run folder)")


def _long_lists(value: Any, dotted: str = "") -> list[tuple[str, int]]:
    """``(dotted key, length)`` of every list in ``value`` longer than ``MAX_LIST_ITEMS``."""
    found: list[tuple[str, int]] = []
    if isinstance(value, dict):
        for key, child in value.items():
            found += _long_lists(child, f"{dotted}.{key}" if dotted else str(key))
    elif isinstance(value, list):
        if len(value) > MAX_LIST_ITEMS:
            return [(dotted, len(value))]
        for child in value:
            found += _long_lists(child, dotted)
    return found


def validate_component(kind: str, dotted: str, table: dict[str, Any], plugins, problem,
                       also: list[str] = (), *, saved: bool = False) -> ComponentTable | None:
    """The ``ComponentTable`` of the component table ``table`` at ``dotted`` (its ``kind`` popped), or None
    after reporting each problem through ``problem(path, message)``; ``saved``: a run folder's table,
    whose renamed keys are read under their new names."""
    registry = plugins.registry(kind)
    name = table.pop("kind", None)
    if name is None:
        problem(f"{dotted}.kind", f"missing; name the {registry.label} to use. Installed: {', '.join(registry.names()) or 'none'}")
        return None
    if not isinstance(name, str) or name not in registry:
        message = unknown_name_message(f"{registry.label} kind", str(name), registry.names())
        message += "".join(f" Note: {n}" for n in registry.notes)
        problem(f"{dotted}.kind", message)
        return None
    component = registry.get(name)
    if saved:
        table = rename_keys(component.params, table)
    params = _validate_model(component.params, table, dotted, problem, also)
    if params is None:
        return None
    # a component may check how its parameters fit together: check_params(params) -> problems,
    # each "kind.key: message" or a plain message about the whole table
    try:
        found = component.check_params(params)
    except TunekitError as exc:
        found = [str(exc)]
    for message in found:
        problem(*component_problem(message, kind, dotted))
    return ComponentTable(dotted, component, params)


def component_problem(message: str, kind: str, dotted: str) -> tuple[str, str]:
    """``(recipe key, text)`` of a problem a component states as ``"<kind>.<key>: text"``, its key put
    under the table ``dotted`` (``reward.scale: ...`` of the term ``[reward.shaping]`` is
    ``reward.shaping.scale``), or ``(dotted, message)`` for one about the whole table."""
    head, sep, rest = str(message).partition(": ")
    if sep and head.startswith(f"{kind}.") and " " not in head:
        return dotted + head[len(kind):], rest
    return dotted, str(message)


def _validate_model(model: type[BaseModel], table: dict[str, Any], dotted: str, problem,
                    also: list[str] = ()) -> BaseModel | None:
    try:
        return model(**table)
    except pydantic.ValidationError as exc:
        fields = [*model.model_fields, *also]  # also: settings keys valid in the same table
        for error in exc.errors():
            loc = ".".join(f'"{p}"' if "." in str(p) else str(p) for p in error["loc"])
            key = f"{dotted}.{loc}" if loc else dotted
            renamed = renamed_key_message(model, str(error["loc"][-1]), key) if len(error["loc"]) == 1 else None
            if error["type"] == "extra_forbidden" and renamed:
                problem(key, renamed)
            elif error["type"] == "extra_forbidden":
                bad = str(error["loc"][-1])
                valid = fields if len(error["loc"]) == 1 else _nested_fields(model, error["loc"])
                suggestion = closest(bad, valid)
                hint = f"; did you mean {suggestion!r}?" if suggestion else ""
                problem(key, f"unknown key{hint} Valid keys: {', '.join(valid) or 'none'}")
            elif error["type"] == "missing":
                problem(key, "required key is missing")
            else:
                shown = repr(error.get("input"))
                shown = shown if len(shown) <= 120 else shown[:117] + "..."
                valid = _valid_range(model, error["loc"], error["type"])
                text = str(error["ctx"]["error"]) if error["type"] == "value_error" and "ctx" in error else error["msg"]
                problem(key, f"{text}, got {shown}" + (f"; valid: {valid}" if valid else ""))
        return None
    except TunekitError as exc:
        problem(dotted, str(exc))
        return None


_BOUND_ERRORS = ("greater_than_equal", "greater_than", "less_than_equal", "less_than")


def _valid_range(model: type[BaseModel], loc: tuple, error: str) -> str | None:
    """``'1 to 10000000000'``, ``'> 0'`` or ``'1 to 4096 items'``: the bounds of the top-level field ``loc`` of
    ``model`` that the pydantic ``error`` type broke (None for other errors)."""
    field = model.model_fields.get(str(loc[0])) if len(loc) == 1 else None
    if field is None:
        return None
    if error in ("too_short", "too_long"):
        lengths = {name: getattr(m, name) for m in field.metadata for name in ("min_length", "max_length")
                   if getattr(m, name, None) is not None}
        if lengths:
            return f"{lengths.get('min_length', 0)} to {lengths.get('max_length', 'any number of')} items"
        return None
    if error not in _BOUND_ERRORS:
        return None
    bounds = {name: getattr(m, name) for m in field.metadata for name in ("ge", "gt", "le", "lt") if hasattr(m, name)}
    if "ge" in bounds and "le" in bounds:
        return f"{bounds['ge']} to {bounds['le']}"
    parts = [f"{sign} {bounds[name]}" for name, sign in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<"))
             if name in bounds]
    return " and ".join(parts) or None


def _nested_fields(model: type[BaseModel], loc: tuple) -> list[str]:
    """Field names of the sub-table at ``loc[:-1]`` of ``model`` (a nested settings model)."""
    for part in loc[:-1]:
        field = model.model_fields.get(str(part))
        annotation = field.annotation if field is not None else None
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return []
        model = annotation
    return list(model.model_fields)


def field_problem(key: str, components: dict[str, ComponentTable], settings: dict[str, BaseModel],
                  data: dict[str, Any]) -> str | None:
    """Why the dotted recipe path ``key`` names no field that an override could set (None if it does)."""
    parts = key.split(".")
    if len(parts) == 1:
        return None if key in ("seed",) else f"{key!r} is not a recipe field that can be searched (try seed or a table field)"
    table, rest = parts[0], parts[1:]
    if table == "reward":
        if len(rest) != 2:
            return "reward paths look like reward.<term>.<parameter> (e.g. reward.direction.weight)"
        name = rest[0]
        spec = components.get(f"reward.{name}")
        if spec is None:
            return unknown_name_message("reward term", name, [p.split(".", 1)[1] for p in components if p.startswith("reward.")])
        fields = ["weight", *spec.component.params.model_fields]
        field = rest[1]
    elif table in COMPONENT_TABLES:
        spec = components.get(table)
        if spec is None:
            return f"the recipe has no [{table}] table"
        fields, field = list(spec.component.params.model_fields), ".".join(rest)
    elif table in SETTINGS_TABLES and table != "tune":
        fields, field = list(SETTINGS_TABLES[table].model_fields), ".".join(rest)
    else:
        return f"{table!r} is not a table whose fields can be searched; tables: {', '.join(t for t in TABLES if t != 'tune')}"
    if field not in fields:
        return unknown_name_message(f"field of [{'.'.join(parts[:-1])}]", field, fields)
    return None


def _drop_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value
