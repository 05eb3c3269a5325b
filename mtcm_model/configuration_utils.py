"""What every config shares: dataclass (de)serialisation, ``replace`` and value checks."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, TypeVar

C = TypeVar("C", bound="ConfigMixin")


class ConfigMixin:
    """Mixed into the config dataclasses: ``replace``, ``to_dict`` / ``from_dict`` (unknown keys refused)."""

    model_type: ClassVar[str] = ""  # the registry key of the model a config describes ("" for TrainConfig)

    def replace(self: C, **changes: Any) -> C:
        """A copy with some fields changed (checked again by ``__post_init__``)."""
        unknown = sorted(set(changes) - field_names(type(self)))
        if unknown:
            raise ValueError(f"{self.describe()} has no field(s) {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (tuples become lists in JSON)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls: type[C], d: dict[str, Any]) -> C:
        """The config from ``to_dict``'s output; unknown fields are an error."""
        if not isinstance(d, dict):
            raise ValueError(f"expected an object, got {type(d).__name__}")
        unknown = sorted(set(d) - field_names(cls))
        if unknown:
            raise ValueError(f"unknown config field(s): {', '.join(unknown)}")
        return cls(**d)

    @classmethod
    def describe(cls) -> str:
        return cls.model_type or cls.__name__


def field_names(cls: type) -> set[str]:
    """The dataclass field names of a config class."""
    return {f.name for f in dataclasses.fields(cls)}


def as_tuples(cfg: Any, *names: str) -> None:
    """JSON gives lists: store these fields as tuples (frozen widths, comparable configs)."""
    for name in names:
        setattr(cfg, name, tuple(getattr(cfg, name)))


MAX_WIDTH = 1 << 16  # any size field: a config above it describes no model a laptop (or this code) can hold
MAX_DEPTH = 64  # layers of a stack: building 10^4 layers, even on the meta device, takes minutes and gigabytes


def check_int_range(cfg: Any, *names: str, least: int, most: int) -> None:
    """ValueError unless each field is an integer in [least, most] (checked before anything is built)."""
    for name in names:
        v = getattr(cfg, name)
        if not isinstance(v, int) or isinstance(v, bool) or not least <= v <= most:
            raise ValueError(f"{name} must be an integer in [{least}, {most}], got {v!r}")


def check_positive_ints(cfg: Any, *names: str, most: int = MAX_WIDTH) -> None:
    """ValueError unless each field is an integer in [1, most]."""
    check_int_range(cfg, *names, least=1, most=most)


def check_widths(cfg: Any, *names: str) -> None:
    """ValueError unless each field is a non-empty list of widths >= 1."""
    for name in names:
        dims = getattr(cfg, name)
        if not isinstance(dims, (list, tuple)) or not 1 <= len(dims) <= MAX_DEPTH:
            raise ValueError(f"{name} must be a list of 1 to {MAX_DEPTH} widths, got {dims!r}"[:200])
        if any(not isinstance(d, int) or isinstance(d, bool) or not 1 <= d <= MAX_WIDTH for d in dims):
            raise ValueError(f"{name} must be a non-empty list of widths >= 1, got {dims!r}")


def check_non_negative(cfg: Any, *names: str) -> None:
    """ValueError unless each field is >= 0."""
    for name in names:
        if not getattr(cfg, name) >= 0:
            raise ValueError(f"{name} must be >= 0, got {getattr(cfg, name)}")


def check_betas(cfg: Any, *names: str) -> None:
    """ValueError unless each field is an Adam (beta1, beta2) pair in [0, 1)."""
    for name in names:
        b = getattr(cfg, name)
        if len(b) != 2 or not all(0 <= x < 1 for x in b):
            raise ValueError(f"{name} must be two values in [0, 1), got {b!r}")
