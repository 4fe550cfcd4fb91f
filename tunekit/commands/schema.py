"""``tunekit schema``: a JSON Schema of recipes, for TOML editors (taplo, Even Better TOML).

The schema knows the installed plugins: each component table's ``kind`` is an enum of the
registered names, and each kind's parameters (types, constraints, defaults, descriptions) apply
when the table names it. Tables without ``kind`` (extending a recipe) get no parameter checks;
required parameters are not required (a child recipe inherits them). It is an editor's aid:
``tunekit validate`` remains the check.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

SCHEMA_ID = "https://tunekit.invalid/recipe.schema.json"


def _model_schema(model, defs: dict[str, Any]) -> dict[str, Any]:
    """The properties of a pydantic model's JSON schema, its ``$defs`` moved into ``defs``."""
    try:
        schema = model.model_json_schema()
    except Exception:  # a parameter type JSON Schema cannot express (arbitrary classes)
        schema = {"properties": {name: {"description": field.description or ""}
                                 for name, field in model.model_fields.items()}}
    for name, definition in schema.pop("$defs", {}).items():
        defs.setdefault(name, definition)
    properties = schema.get("properties", {})
    for prop in properties.values():
        prop.pop("title", None)
    return properties


def _component_table(registry, defs: dict[str, Any], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    extra = dict(extra or {})
    names = registry.names()
    table: dict[str, Any] = {
        "type": "object",
        "description": f"a {registry.label}: kind names it (tunekit list {registry.kind})",
        "properties": {"kind": {"enum": names, "description": f"the {registry.label} (installed: {', '.join(names)})"},
                       **extra},
        "allOf": [],
    }
    for component in registry:
        properties = {"kind": {"const": component.name}, **extra, **_model_schema(component.params, defs)}
        table["allOf"].append({
            "if": {"properties": {"kind": {"const": component.name}}, "required": ["kind"]},
            "then": {"properties": properties, "additionalProperties": False,
                     "description": f"{component.name} ({component.owner}): {component.description}"},
        })
    return table


def recipe_schema(plugins=None) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a recipe file with the installed plugins' kinds and parameters."""
    from tunekit.plugins import get_plugins
    from tunekit.recipe import COMPONENT_SETTINGS, COMPONENT_TABLES, SCALARS, SETTINGS_TABLES, RewardWeight

    plugins = plugins or get_plugins()
    defs: dict[str, Any] = {}
    json_types = {int: "integer", str: "string", float: "number", bool: "boolean"}
    properties: dict[str, Any] = {name: {"type": json_types[kind]} for name, kind in SCALARS.items()}
    properties["extends"]["description"] = ("the recipe this one starts from: a path relative to this file, or "
                                            "tunekit:NAME for a built-in one (tunekit:agents/td3.toml)")
    for table in COMPONENT_TABLES:
        extra = _model_schema(COMPONENT_SETTINGS[table], defs) if table in COMPONENT_SETTINGS else None
        properties[table] = _component_table(plugins.registry(table), defs, extra)
    reward = _component_table(plugins.registry("reward"), defs, _model_schema(RewardWeight, defs))
    reward["description"] = "a reward term; kind defaults to the table's name; false drops an inherited term"
    properties["reward"] = {"type": "object",
                            "additionalProperties": {"if": {"type": "boolean"}, "then": {"const": False}, "else": reward}}
    for table, model in SETTINGS_TABLES.items():
        properties[table] = {"type": "object", "description": (model.__doc__ or "").strip().split("\n")[0],
                             "properties": _model_schema(model, defs), "additionalProperties": False}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "tunekit recipe",
        "type": "object",
        "properties": properties,
        "additionalProperties": False,
        "$defs": defs,
    }


@click.command(name="schema")
@click.option("--out", type=click.Path(dir_okay=False), help="file to write (default: print it)")
def schema(out):
    """Write a JSON Schema of recipes with the installed plugins' kinds and parameters (for TOML editors).

    Even Better TOML / taplo: put  #:schema ./recipe.schema.json  on a recipe's first line, or map
    recipes to the file in .taplo.toml ([[rule]] with schema.path).
    """
    from tunekit.commands.shared import loaded_plugins

    text = json.dumps(recipe_schema(loaded_plugins()), indent=2, default=str)
    if out:
        Path(out).write_text(text + "\n", encoding="utf-8")
        click.echo(f"written: {out}")
    else:
        click.echo(text)
