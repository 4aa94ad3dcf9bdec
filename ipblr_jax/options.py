"""Option groups: the small frozen classes that each owner (an agent family, an env)
keeps its options in, and the checks their constructors make.

A group is a frozen dataclass (static options) or a NamedTuple (traced ones). This
module imports nothing else of the package, so every owner can use it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp


def group_fields(cls) -> tuple[str, ...]:
    """The field names of an options group (a frozen dataclass or a NamedTuple)."""
    if dataclasses.is_dataclass(cls):
        return tuple(field.name for field in dataclasses.fields(cls))
    return tuple(cls._fields)


def check_names(allowed: Sequence[str], owner: str, names) -> None:
    """The one check of an owner's key names: the first of ``names`` that is not in
    ``allowed`` is a ``ValueError`` that names it, ``owner`` (e.g. ``agent dqn``) and
    the keys it does have."""
    unknown = [name for name in names if name not in allowed]
    if unknown:
        has = f"its options are {', '.join(allowed)}" if allowed else "it has none"
        raise ValueError(f"{unknown[0]} does not apply to {owner}; {has}")


def build_group(cls, owner: str, values: Mapping[str, Any]):
    """``cls(**values)``; a key that ``cls`` does not have is a ``ValueError`` that
    names it, ``owner`` (e.g. ``agent dqn``) and the keys it does have
    (:func:`check_names`)."""
    check_names(group_fields(cls), owner, values)
    return cls(**values)


def group_dict(group) -> dict[str, Any]:
    """An options group as plain values, in field order (``()``: none)."""
    if group == ():
        return {}
    return {name: getattr(group, name) for name in group_fields(type(group))}


def check_choice(name: str, value: Any, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")


def check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false, got {value!r}")


def check_int(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def is_number(value: Any) -> bool:
    """A plain finite number (not a bool); traced values are not numbers here."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return math.isfinite(value)


def check_number(name: str, value: Any, ok, allowed: str) -> None:
    """``ValueError`` unless a plain ``value`` is a finite number with ``ok(value)``;
    arrays (traced or not) are left alone."""
    if isinstance(value, (jax.Array, jnp.ndarray)):
        return
    if not is_number(value) or not ok(value):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
