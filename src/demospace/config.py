"""Validated configuration dataclasses.

Configs are plain dataclasses whose defaults are the dissertation's values.
:func:`from_mapping` builds one from a dict (YAML/JSON), rejecting unknown keys
(with a suggestion) and values of the wrong type; each dataclass may define
``check()`` for ranges. Errors name the full key path, e.g. ``model.beta``.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

from demospace.errors import ConfigError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

C = TypeVar("C", bound="DataclassInstance")

#: the range of an integer config value (what numpy and torch accept as a 64-bit integer)
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{key}: {value!r} is not a valid {' or '.join(map(_type_name, args))}.")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{key}: {value!r} is not one of {list(args)}.")
        return value
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}.")
        inner = args[0] if args else Any
        out = [_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a mapping, got {value!r}.")
        vt = args[1] if len(args) == 2 else Any
        return {str(k): _coerce(v, vt, f"{key}.{k}") for k, v in value.items()}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):  # a dataclass type hint: a nested config
        return from_mapping(tp, value, key)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}.")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if not (isinstance(value, float) and value.is_integer()):
                raise ConfigError(f"{key}: expected an integer, got {value!r}.")
            value = int(value)
        if not INT64_MIN <= value <= INT64_MAX:
            raise ConfigError(f"{key}: {value} does not fit in 64 bits; use an integer between "
                              f"{INT64_MIN} and {INT64_MAX}.")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            if isinstance(value, str):
                try:
                    return float(value)
                except ValueError:
                    pass
            raise ConfigError(f"{key}: expected a number, got {value!r}.")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}.")
        return value
    return value


def from_mapping(cls: type[C], data: Mapping[str, Any] | None, prefix: str = "") -> C:
    """Build dataclass `cls` from `data`, validating keys, types and ranges."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping of keys to values, "
                          f"got {data!r}.")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for key, value in data.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        if key not in fields:
            close = difflib.get_close_matches(str(key), fields, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"unknown config key {path!r}.{hint} Known keys: "
                              f"{', '.join(sorted(fields))}.")
        kwargs[key] = _coerce(value, hints[key], path)
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if check is not None:
        try:
            check()
        except ConfigError as exc:
            raise ConfigError(f"{prefix + '.' if prefix else ''}{exc}") from None
    return obj


def read_yaml(path: str | Path, what: str = "config file", error: type[Exception] = ConfigError) -> Any:
    """The contents of a YAML (or JSON) file; a missing or malformed file is `error` naming it.
    Never constructs Python objects (safe_load)."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{p}: {what} not found.")
    try:
        return yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise error(f"{p}: not valid YAML/JSON ({yaml_problem(exc)}).") from None
    except UnicodeDecodeError as exc:
        raise error(f"{p}: not a text file ({exc.reason} at byte {exc.start}); give a YAML or JSON file.") from None


def yaml_problem(exc: yaml.YAMLError) -> str:
    """A YAML parser error as one line: what is wrong and where (line and column, 1-based).
    A Python tag (``!!python/...``) is named as refused: safe_load never constructs objects."""
    problem = str(getattr(exc, "problem", None) or exc).replace("\n", " ")
    if isinstance(exc, yaml.constructor.ConstructorError) and "constructor for the tag" in problem:
        tag = problem.split("tag", 1)[1].strip(" '")
        problem = f"the tag {tag!r} is refused (only plain YAML values are read, never Python objects)"
    context = getattr(exc, "context", None)
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{context + ': ' if context else ''}{problem}{where}"


def set_dotted(d: dict[str, Any], dotted: str, value: Any) -> None:
    """Set `a.b.c` in the nested dict `d`, creating sections as needed."""
    keys = dotted.split(".")
    if not all(keys):
        raise ConfigError(f"override key {dotted!r}: write section.key (no empty parts), e.g. model.beta.")
    for k in keys[:-1]:
        d = d.setdefault(k, {})
        if not isinstance(d, dict):
            raise ConfigError(f"{dotted}: {k!r} is a value, not a section; check the key.")
    d[keys[-1]] = value


def parse_override(item: str, example: str = "model.beta=0.1") -> tuple[str, Any]:
    """`key.path=value` as (key, value), the value parsed as YAML (safe_load)."""
    if "=" not in item:
        raise ConfigError(f"override {item!r}: write it as key.path=value, e.g. {example}.")
    key, value = item.split("=", 1)
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise ConfigError(f"override {item!r}: the value is not valid YAML ({yaml_problem(exc)}); "
                          f"write a plain number, word or [list], e.g. {example}.") from None


def to_dict(obj: Any) -> dict[str, Any]:
    """A dataclass as a JSON-ready dict (tuples become lists)."""
    return dataclasses.asdict(obj)


def require(cond: bool, key: str, message: str) -> None:
    """Raise ConfigError naming `key` unless `cond` holds."""
    if not cond:
        raise ConfigError(f"{key}: {message}")
