"""Typed task configs: frozen dataclasses that reject unknown keys and wrong types.

:func:`make_config` builds a config from keyword arguments, checks every value
against its field's annotation (a bool field takes only ``True``/``False``, an int
field only integers, a float field any real number, a ``tuple[int, int]`` field a
pair) and raises a ``ValueError`` naming the field and the value otherwise.
:func:`parse_value` turns the text of a command-line ``KEY=VALUE`` into the
field's type: bools from ``true/false/1/0/yes/no/on/off`` (any case), ints,
floats, tuples (``640,480``, ``(640, 480)`` or ``[640, 480]``), ``none`` for an
optional field, JSON objects for dict and dataclass fields.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")

TRUE_WORDS = ("true", "1", "yes", "on")
FALSE_WORDS = ("false", "0", "no", "off")
NONE_WORDS = ("none", "null")


def _hints(cls) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001 - an annotation that does not resolve: no checks
        return {}


def _name(hint) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def coerce(hint, value: Any, where: str) -> Any:
    """``value`` as a value of type ``hint`` (ints for floats, lists for tuples, dicts
    for dataclasses), or a ``ValueError`` naming ``where`` and the value."""
    origin = typing.get_origin(hint)
    bad = ValueError(f"{where} must be {_describe(hint)}, got {value!r} "
                     f"({type(value).__name__})")
    if hint is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise bad
    if hint is int:
        if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
            return int(value)
        raise bad
    if hint is float:
        if isinstance(value, (int, float, np.integer, np.floating)) and \
                not isinstance(value, (bool, np.bool_)):
            return float(value)
        raise bad
    if hint is str:
        if isinstance(value, str):
            return value
        raise bad
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple, np.ndarray)):
            raise bad
        value = list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise bad
        return tuple(coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return coerce(a, value, where)
            except (ValueError, TypeError):
                continue
        raise bad
    if origin is typing.Literal:
        if value in typing.get_args(hint):
            return value
        raise bad
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        if isinstance(value, dict):
            return make_config(hint, **value)
        raise bad
    return value  # an annotation without a check here (callables, classes)


def _describe(hint) -> str:
    if hint is bool:
        return "true or false"
    if hint is int:
        return "an integer"
    if hint is float:
        return "a number"
    if hint is str:
        return "a string"
    origin = typing.get_origin(hint)
    if origin is tuple:
        return f"a tuple {str(hint).replace('typing.', '')}"
    if origin in (typing.Union, types.UnionType):
        return " or ".join("none" if a is type(None) else _describe(a)
                           for a in typing.get_args(hint))
    return f"a {_name(hint)}"


def parse_value(hint, text: str, where: str) -> Any:
    """The command-line text ``text`` as a value of type ``hint`` (see the module
    docstring); anything else is a ``ValueError`` naming ``where`` and the text."""
    if not isinstance(text, str):
        return coerce(hint, text, where)
    s = text.strip()
    origin = typing.get_origin(hint)
    bad = ValueError(f"{where}={text!r}: must be {_describe(hint)}")
    if hint is bool:
        low = s.lower()
        if low in TRUE_WORDS:
            return True
        if low in FALSE_WORDS:
            return False
        raise ValueError(f"{where}={text!r}: must be true or false "
                         f"({'/'.join(TRUE_WORDS)} or {'/'.join(FALSE_WORDS)}, any case)")
    if hint is int:
        try:
            return int(s, 10)
        except ValueError:
            try:
                f = float(s)
            except ValueError:
                raise bad from None
            if math.isfinite(f) and f.is_integer():
                return int(f)  # 1e5
            raise bad from None
    if hint is float:
        try:
            return float(s)
        except ValueError:
            raise bad from None
    if hint is str:
        return text
    if origin is tuple:
        inner = s[1:-1] if len(s) >= 2 and s[0] + s[-1] in ("()", "[]") else s
        parts = [p for p in (x.strip() for x in inner.split(",")) if p]
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(parse_value(args[0], p, f"{where}[{i}]") for i, p in enumerate(parts))
        if len(parts) != len(args):
            raise ValueError(f"{where}={text!r}: must be {len(args)} values, e.g. "
                             f"{','.join('1' for _ in args)}")
        return tuple(parse_value(a, p, f"{where}[{i}]") for i, (a, p) in
                     enumerate(zip(args, parts)))
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if type(None) in args and s.lower() in NONE_WORDS:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return parse_value(a, text, where)
            except (ValueError, TypeError):
                continue
        raise bad
    if origin is typing.Literal:
        for v in typing.get_args(hint):
            if str(v) == s:
                return v
        raise bad
    if origin is dict or hint is dict or (isinstance(hint, type) and
                                           dataclasses.is_dataclass(hint)):
        try:
            obj = json.loads(s)
        except json.JSONDecodeError:
            raise ValueError(f"{where}={text!r}: must be a JSON object, e.g. "
                             "'{\"key\": 1}'") from None
        if not isinstance(obj, dict):
            raise ValueError(f"{where}={text!r}: must be a JSON object")
        return coerce(hint, obj, where) if origin is not dict else obj
    if origin is list or hint is list:
        try:
            obj = json.loads(s)
        except json.JSONDecodeError:
            raise bad from None
        if not isinstance(obj, list):
            raise bad
        return obj
    raise ValueError(f"{where} cannot be set from text (its type is {_name(hint)})")


def field_types(cls) -> dict[str, Any]:
    """Field name -> annotation of the init fields of dataclass ``cls``."""
    hints = _hints(cls)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(cls) if f.init}


def parse_overrides(cls, items: dict[str, str]) -> dict[str, Any]:
    """``KEY=VALUE`` texts of ``cls``'s fields as typed values (unknown keys refused)."""
    types_ = field_types(cls)
    if unknown := sorted(set(items) - set(types_)):
        raise ValueError(f"unknown {cls.__name__} key(s) {unknown}; valid keys: "
                         f"{', '.join(types_)}")
    return {k: parse_value(types_[k], v, k) for k, v in items.items()}


def make_config(cls: type[T], config: T | None = None, /, **kwargs: Any) -> T:
    """Build ``cls`` from keyword arguments (optionally over a base ``config``).

    Unknown keys raise a ``ValueError`` that lists the valid ones, also when they
    come through ``gym.make(id, **kwargs)`` or ``parallel_env(**kwargs)``; a value
    of the wrong type (e.g. the string ``"False"`` for a bool) raises a
    ``ValueError`` naming the field and the value (:func:`coerce`).
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    types_ = field_types(cls)
    unknown = sorted(set(kwargs) - set(types_))
    if unknown:
        raise ValueError(
            f"unknown {cls.__name__} key(s) {unknown}; valid keys: {', '.join(types_)}"
        )
    kwargs = {k: coerce(types_[k], v, k) for k, v in kwargs.items()}
    if config is not None:
        if not isinstance(config, cls):
            raise TypeError(f"config must be a {cls.__name__}, got {type(config).__name__}")
        return dataclasses.replace(config, **kwargs)
    return cls(**kwargs)


def config_dict(config: Any) -> dict[str, Any]:
    """A JSON-friendly dict of a config dataclass."""
    out = dataclasses.asdict(config)
    return out
