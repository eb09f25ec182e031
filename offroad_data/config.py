"""The one config loader: TOML sections into frozen dataclasses, strictly.

Every configurable part of the toolkit (the simulator, ``build``, ``synth``, ``split``,
``train``, the study) is a frozen dataclass with defaults in code, read from a TOML section
by :func:`load_section` or built from a mapping by :func:`from_dict`. Keys left out keep
their defaults; an unknown key, a value of the wrong type (no silent ``int(2.9)``, no
``"3"`` for a number, no ``true`` for a number) or a bad value (checked by the dataclass's
``__post_init__``) is an error that names the file, the section and the key. A file's
sections must all be sections the toolkit knows (so ``[trian]`` is an error, not ignored).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
from pathlib import Path
from typing import Any, TypeVar, Union

from offroad_data.errors import OffroadDataError
from offroad_data.files import check_input

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

T = TypeVar("T")

# Every top-level section a config file of this toolkit may hold. The simulator's own
# file has its sections at the top ([terrain], [road], ...); in a study file they sit
# under [simulate].
SECTIONS = ("simulate", "build", "synth", "split", "train", "study", "eval", "quick")


def read_toml(path: str | Path, *, error: type[Exception] = OffroadDataError
              ) -> dict[str, Any]:
    """The parsed TOML file; a missing or malformed file is ``error`` naming it."""
    path = Path(path)
    try:
        check_input(path, "config file")
    except OffroadDataError as err:
        raise error(str(err)) from None
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError as err:
        raise error(f"config file {path} does not exist") from err
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"cannot read config file {path}: {err}") from err
    except tomllib.TOMLDecodeError as err:
        raise error(f"config file {path} is not valid TOML: {err}") from err


def check_sections(doc: dict[str, Any], where: str, *,
                   known: tuple[str, ...] = SECTIONS,
                   error: type[Exception] = OffroadDataError) -> None:
    """Every top-level key of ``doc`` is a known section (a table)."""
    for name, value in doc.items():
        if name not in known:
            raise error(f"{where}: unknown section [{name}]; known: "
                        f"{', '.join(f'[{k}]' for k in known)}")
        if not isinstance(value, dict):
            raise error(f"{where}: [{name}] must be a table, got {value!r}")


def load_section(path: str | Path | None, section: str, cls: type[T], *,
                 error: type[Exception] = OffroadDataError,
                 overrides: dict[str, Any] | None = None,
                 sections: tuple[str, ...] = SECTIONS) -> T:
    """``cls`` from the ``[section]`` of a TOML file (defaults for a missing section or
    ``path`` None), with ``overrides`` (command-line options; None values ignored) on top.
    Every section of the file must be one of ``sections``."""
    data: dict[str, Any] = {}
    where = "command-line options"
    if path is not None:
        doc = read_toml(path, error=error)
        check_sections(doc, str(path), known=sections, error=error)
        data = dict(doc.get(section, {}))
        where = str(path)
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return from_dict(cls, data, where=where, section=section, error=error)


def from_dict(cls: type[T], data: Any, *, where: str, section: str = "",
              error: type[Exception] = OffroadDataError) -> T:
    """``cls`` from a nested mapping (a nested dataclass is a sub-table): unknown keys,
    wrong types and bad values are ``error`` naming the file ``where``, the section
    (``[build.map]``) and the key."""
    at = f"{where} [{section}]" if section else where
    if not isinstance(data, dict):
        raise error(f"{at}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise error(f"{at}: unknown key(s) {', '.join(unknown)}; known: {', '.join(fields)}")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            sub = f"{section}.{name}" if section else name
            kwargs[name] = from_dict(hint, value, where=where, section=sub, error=error)
        else:
            kwargs[name] = _coerce(value, hint, f"{at}: {name}", error)
    try:
        return cls(**kwargs)
    except (error, OffroadDataError, TypeError, ValueError) as err:
        raise error(f"{at}: {err}") from err


def to_dict(obj: Any) -> Any:
    """Plain-JSON form of a config dataclass (tuples as lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(x) for x in obj]
    if isinstance(obj, dict):
        return {k: to_dict(x) for k, x in obj.items()}
    return obj


def _coerce(value: Any, hint: Any, key: str, error: type[Exception]) -> Any:
    """``value`` checked against the type ``hint``; ``key`` names it in errors."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        for a in options:
            try:
                return _coerce(value, a, key, error)
            except error:
                if len(options) == 1:
                    raise
        raise error(f"{key} must be one of {', '.join(map(_name, options))}, got {value!r}")
    if hint is bool:
        if not isinstance(value, bool):
            raise error(f"{key} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(f"{key} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(f"{key} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise error(f"{key} must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise error(f"{key} must be a string, got {value!r}")
        return value
    if origin in (tuple, list):
        what = ("numbers" if args and all(a in (int, float) for a in args if a is not Ellipsis)
                else "values")
        if not isinstance(value, (list, tuple)):
            raise error(f"{key} must be a list of {what}, got {value!r}")
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            items = [_coerce(v, args[0], key, error) for v in value] if args else list(value)
            return items if origin is list else tuple(items)
        if len(value) != len(args):
            raise error(f"{key} must be a list of {len(args)} {what}, got {value!r}")
        return tuple(_coerce(v, a, key, error) for v, a in zip(value, args, strict=True))
    if hint is Any:
        return value
    raise error(f"{key}: values of type {_name(hint)} cannot be configured")


def _name(hint: Any) -> str:
    return getattr(hint, "__name__", str(hint))
