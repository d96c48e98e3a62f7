"""Validation of store attributes against ``schemas/store.schema.json``."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema

from depthkit.errors import StoreError

__all__ = ["load_schema", "schema_path", "validate"]


def schema_path(name: str) -> Path:
    """Locate a schema file: packaged copy first, then the source tree's ``schemas/``."""
    packaged = resources.files("depthkit").joinpath("_schemas", name)
    if packaged.is_file():
        return Path(str(packaged))
    source = Path(__file__).resolve().parents[2] / "schemas" / name
    if source.is_file():
        return source
    raise FileNotFoundError(f"schema {name} is not installed with depthkit")


@cache
def load_schema(name: str) -> dict[str, Any]:
    with open(schema_path(name), encoding="utf-8") as f:
        schema: dict[str, Any] = json.load(f)
    return schema


def validate(instance: Any, schema_file: str, definition: str | None, where: str) -> None:
    """Raise `StoreError` naming `where` and the first violation, if any."""
    schema = load_schema(schema_file)
    if definition is not None:
        schema = {"$ref": f"#/$defs/{definition}", "$defs": schema["$defs"]}
    validator = jsonschema.Draft202012Validator(schema)
    error = jsonschema.exceptions.best_match(validator.iter_errors(instance))
    if error is not None:
        field = "/".join(str(p) for p in error.absolute_path) or "attributes"
        raise StoreError(f"{where}: invalid {field}: {error.message}")
