"""Typed, frozen settings read from TOML, with every error reported at once under its key path.

A settings section is a frozen dataclass whose fields are declared with `param(...)`: the default, a
one-line description with the unit, and bounds. The same declarations validate a file, document it
(`render_toml` writes the commented default file) and are the single source for the README's tables.

Written by hand because the libraries that validate into dataclasses (msgspec, pydantic) stop at the
first error or name fields differently from the TOML key path that users see.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Callable, Literal, get_args, get_origin


class SettingsError(ValueError):
    """Raised with every problem found in a settings document, each naming its key path."""

    def __init__(self, errors: list[str], source: str = "") -> None:
        self.errors = errors
        head = f"{source}: " if source else ""
        if len(errors) == 1:   # one line, as a command-line error
            super().__init__(head + errors[0])
        else:
            super().__init__(head + f"{len(errors)} error(s)\n" + "\n".join(f"  {e}" for e in errors))


def param(default: Any, doc: str, *, gt=None, ge=None, lt=None, le=None,
          search: tuple[float, float] | None = None, check: Callable[[Any], str | None] | None = None) -> Any:
    """Declare a settings field with its default, description (with unit) and bounds; `search` is the
    [low, high] range a parameter search (`pacnav-sim tune`) may try for it; `check` says what is wrong
    with a value (of each element, for a list), or returns None."""
    metadata = {"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "search": search, "check": check}
    if isinstance(default, (list, dict)) or dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def section(cls: type, doc: str) -> Any:
    """Declare a nested section (a settings dataclass with all defaults)."""
    return dataclasses.field(default_factory=cls, metadata={"doc": doc})


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        names = {_type_name(a) for a in args}
        if len(names) == 1:
            return f"list of {len(args)} {names.pop()}s"
        return f"list of ({', '.join(_type_name(a) for a in args)})"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    return {float: "number", int: "integer", bool: "boolean", str: "string", type(None): "none"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _convert(value: Any, tp: Any, key: str, errors: list[str]) -> Any:
    """Convert a TOML value to `tp`, appending an error naming `key` on mismatch."""
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            errors.append(f"{key}: expected a table, got {type(value).__name__}")
            return None
        return _build(tp, value, key + ".", errors)
    if origin in (typing.Union, types.UnionType):
        for option in get_args(tp):
            trial: list[str] = []
            out = _convert(value, option, key, trial)
            if not trial:
                return out
        errors.append(f"{key}: expected {_type_name(tp)}, got {value!r}")
        return None
    if origin is Literal:
        if value not in get_args(tp):
            errors.append(f"{key}: must be one of {_type_name(tp)}, got {value!r}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list):
            errors.append(f"{key}: expected {_type_name(tp)}, got {value!r}")
            return None
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]", errors) for i, v in enumerate(value))
        if len(value) != len(args):
            errors.append(f"{key}: expected {len(args)} values, got {len(value)}")
            return None
        return tuple(_convert(v, a, f"{key}[{i}]", errors) for i, (v, a) in enumerate(zip(value, args)))
    if tp is type(None):
        if value is not None:
            errors.append(f"{key}: expected none")
        return None
    if tp is bool:
        if not isinstance(value, bool):
            errors.append(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            errors.append(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            errors.append(f"{key}: expected a number, got {value!r}")
            return value
        if not math.isfinite(value):
            errors.append(f"{key}: must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            errors.append(f"{key}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported settings type {tp!r} at {key}")


def _check_bounds(value: Any, meta: typing.Mapping, key: str, errors: list[str]) -> None:
    numbers = value if isinstance(value, tuple) else (value,)
    for number in numbers:
        if isinstance(number, bool) or not isinstance(number, (int, float)):
            continue
        for bound, ok, word in (
            ("gt", lambda v, b: v > b, ">"),
            ("ge", lambda v, b: v >= b, ">="),
            ("lt", lambda v, b: v < b, "<"),
            ("le", lambda v, b: v <= b, "<="),
        ):
            limit = meta.get(bound)
            if limit is not None and not ok(number, limit):
                errors.append(f"{key}: must be {word} {limit}, got {number!r}")


def _check_value(value: Any, meta: typing.Mapping, key: str, errors: list[str]) -> None:
    check = meta.get("check")
    if check is None:
        return
    items = enumerate(value) if isinstance(value, tuple) else ((None, value),)
    for index, item in items:
        problem = check(item)
        if problem is not None:
            errors.append(f"{key}{'' if index is None else f'[{index}]'}: {problem}, got {item!r}")


def _build(cls: type, data: dict, prefix: str, errors: list[str]) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for unknown in sorted(set(data) - set(fields)):
        close = difflib.get_close_matches(unknown, fields, n=1)
        hint = f"did you mean '{close[0]}'?" if close else f"known keys: {', '.join(sorted(fields))}"
        errors.append(f"{prefix}{unknown}: unknown key ({hint})")
    values = {}
    for name, f in fields.items():
        if name not in data:
            continue
        key = prefix + name
        before = len(errors)
        value = _convert(data[name], hints[name], key, errors)
        if len(errors) == before:
            _check_bounds(value, f.metadata, key, errors)
        if len(errors) == before:
            _check_value(value, f.metadata, key, errors)
        if len(errors) == before:
            values[name] = value
    if errors:
        return None
    try:
        return cls(**values)
    except ValueError as exc:  # cross-field checks in __post_init__
        errors.append(f"{prefix.rstrip('.') or '(top level)'}: {exc}")
        return None


def from_mapping(cls: type, data: dict, source: str = "") -> Any:
    """Build settings `cls` from a parsed TOML mapping or raise `SettingsError` listing every error."""
    errors: list[str] = []
    result = _build(cls, data, "", errors)
    if errors:
        raise SettingsError(errors, source)
    return result


def read_toml(path: str | Path) -> dict:
    """Parse a TOML file, or raise `SettingsError` saying why it could not be read."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SettingsError(["file not found"], str(path)) from None
    except IsADirectoryError:
        raise SettingsError(["is a directory, not a TOML file"], str(path)) from None
    except UnicodeDecodeError as exc:
        raise SettingsError([f"not UTF-8 text (byte {exc.start}): not a TOML file"], str(path)) from None
    except OSError as exc:
        raise SettingsError([f"cannot be read: {exc.strerror}"], str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError([f"not valid TOML: {exc}"], str(path)) from None


def load_toml(cls: type, path: str | Path) -> Any:
    """Read and validate a TOML file into settings `cls`."""
    return from_mapping(cls, read_toml(path), str(path))


def replace_from_mapping(settings: Any, overrides: dict, prefix: str = "") -> Any:
    """Apply a partial mapping of overrides to existing settings, validating like `from_mapping`."""
    merged = merge(to_mapping(settings), overrides)
    errors: list[str] = []
    result = _build(type(settings), merged, prefix, errors)
    if errors:
        raise SettingsError(errors)
    return result


def merge(base: dict, overrides: dict) -> dict:
    """Deep-merge `overrides` into a copy of `base`."""
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def to_mapping(settings: Any) -> dict:
    """The settings as a plain TOML-compatible mapping (tuples become lists, None is left out)."""
    out = {}
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_mapping(value)
        elif value is None:
            continue
        elif isinstance(value, tuple):
            out[f.name] = [to_mapping(v) if dataclasses.is_dataclass(v) else v for v in value]
        else:
            out[f.name] = value
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return str(value)


def render_toml(settings: Any, header: str = "") -> str:
    """Render settings as a TOML document with each key's description as a comment."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]

    def emit(obj: Any, table: str) -> None:
        hints = typing.get_type_hints(type(obj))
        nested = []
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                nested.append((f, value))
                continue
            doc = f.metadata.get("doc", "")
            bounds = [f"{w} {f.metadata[b]}" for b, w in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
                      if f.metadata.get(b) is not None]
            if f.metadata.get("search") is not None:
                bounds.append("searched in [{}, {}]".format(*f.metadata["search"]))
            lines.append(f"# {doc} [{_type_name(hints[f.name])}{'; ' + ', '.join(bounds) if bounds else ''}]")
            if value is None:
                lines.append(f"# {f.name} =   (unset by default)")
            else:
                lines.append(f"{f.name} = {_toml_value(value)}")
        for f, value in nested:
            name = f"{table}.{f.name}" if table else f.name
            lines.append("")
            lines.append(f"# {f.metadata.get('doc', '')}")
            lines.append(f"[{name}]")
            emit(value, name)

    emit(settings, "")
    return "\n".join(lines).strip() + "\n"
