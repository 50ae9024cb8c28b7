"""Typed task configs: frozen dataclasses that reject unknown keys."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


def make_config(cls: type[T], config: T | None = None, /, **kwargs: Any) -> T:
    """Build ``cls`` from keyword arguments (optionally over a base ``config``).

    Unknown keys raise a ``ValueError`` that lists the valid ones, also when they
    come through ``gym.make(id, **kwargs)`` or ``parallel_env(**kwargs)``.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    valid = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown {cls.__name__} key(s) {unknown}; valid keys: {', '.join(valid)}"
        )
    if config is not None:
        if not isinstance(config, cls):
            raise TypeError(f"config must be a {cls.__name__}, got {type(config).__name__}")
        return dataclasses.replace(config, **kwargs)
    return cls(**kwargs)


def config_dict(config: Any) -> dict[str, Any]:
    """A JSON-friendly dict of a config dataclass."""
    out = dataclasses.asdict(config)
    return out
