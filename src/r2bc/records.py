"""Settings records kept as JSON in a folder's marker (a session's ``session.json``): pydantic writes them and
reads them back. Reading checks every value's type and the record's own checks (its ``__post_init__``), and
refuses a key the record does not have, naming the keys it takes — a hand-edited file with a typo is an error,
not a setting silently dropped."""

from __future__ import annotations

import dataclasses
import typing
from functools import cache

from pydantic import TypeAdapter, ValidationError


@cache
def _adapter(cls) -> TypeAdapter:
    return TypeAdapter(cls)


def record_to_json(record, omit_defaults: tuple[str, ...] = ()) -> dict:
    """``record`` as JSON values (tuples as lists, nested records as objects); the fields named in
    ``omit_defaults`` are left out while they hold their default (so files written before those settings
    existed still read as the same settings)."""
    d = _adapter(type(record)).dump_python(record, mode="json")
    defaults = {f.name: f.default for f in dataclasses.fields(record)}
    return {k: v for k, v in d.items() if not (k in omit_defaults and getattr(record, k) == defaults[k])}


def record_from_json(cls, d: dict, where: str):
    """The record ``cls`` that ``d`` holds; a one-line ValueError naming ``where`` and the setting otherwise."""
    _refuse_unknown(cls, d, where)
    try:
        return _adapter(cls).validate_python(d)
    except ValidationError as err:
        error = err.errors()[0]
        loc = ".".join(str(part) for part in error["loc"])
        message = error["msg"].removeprefix("Value error, ")
        raise ValueError(f"{where}: {loc + ': ' if loc else ''}{message}") from None


def _refuse_unknown(cls, d, where: str, prefix: str = "") -> None:
    if not isinstance(d, dict):
        return  # pydantic says what the value should have been
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [key for key in d if key not in fields]
    if unknown:
        raise ValueError(f"{where}: unknown setting {prefix}{unknown[0]} ({prefix.rstrip('.') or 'it'} takes "
                         f"{', '.join(fields)})")
    hints = typing.get_type_hints(cls)
    for name, value in d.items():
        if dataclasses.is_dataclass(hints[name]):
            _refuse_unknown(hints[name], value, where, f"{prefix}{name}.")
