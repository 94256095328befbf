"""Typed dataclass configs built from JSON-like dicts: the one place unknown keys are refused."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


def _tuples(v: Any) -> Any:
    """JSON gives lists where the frozen configs hold tuples."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list | tuple) else v


def config_from_dict(cls: type[T], data: dict[str, Any], what: str | None = None) -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys raise ``ValueError`` naming them and the
    valid ones (``what`` prefixes the message, default the class name). Lists become tuples."""
    valid = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - valid)
    if unknown:
        raise ValueError(f"{what or cls.__name__}: unknown config key(s) {unknown}; valid keys: {sorted(valid)}")
    return cls(**{k: _tuples(v) for k, v in data.items()})
