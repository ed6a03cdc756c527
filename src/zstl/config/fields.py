"""Declared fields: the types, bounds and choices of params.yaml values, and their checks.

Each field of a section declares its type, its bounds or choices, and its default, once:

    epochs: Count = 50                                      # an int >= 1
    dropout: Annotated[float, Bound(ge=0.0, le=0.9)] = 0.1
    decoder: Literal["transformer", "lstm"] = "transformer"
    horizon: Annotated[int, Fixed(keys.HORIZON)] = keys.HORIZON

``build_section`` builds a section from its parsed mapping, recursively, and checks every
value against its declaration under its key path. A missing or unknown key, a wrong type or
an out-of-range value raises a one-line ``ConfigError`` naming the key, such as
``trajectory.heads must be >= 1, got 0``. Checks that relate two fields, which a declaration
cannot say, are short ``__post_init__`` checks calling ``require``.

Shapes that the dataset schema fixes (``zstl.schema.keys``) are ``Fixed``: params may
repeat them, not change them.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from zstl.core.errors import UserError
from zstl.schema.modalities import split_pair


class ConfigError(UserError, ValueError):
    """A params.yaml value is missing, unknown, mistyped or out of range."""


def require(cond: bool, msg: str) -> None:
    """Raise ``ConfigError(msg)`` unless ``cond``."""
    if not cond:
        raise ConfigError(msg)


@dataclass(frozen=True)
class Bound:
    """Limits of a number, declared on its field: ``Annotated[float, Bound(gt=0)]``."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def check(self, name: str, value: float) -> None:
        inside = (
            (self.ge is None or value >= self.ge)
            and (self.gt is None or value > self.gt)
            and (self.le is None or value <= self.le)
            and (self.lt is None or value < self.lt)
        )
        require(inside, f"{name} must be {self.describe()}, got {value}")

    def describe(self) -> str:
        lower = f"[{self.ge}" if self.ge is not None else f"({self.gt}" if self.gt is not None else ""
        upper = f"{self.le}]" if self.le is not None else f"{self.lt})" if self.lt is not None else ""
        if lower and upper:
            return f"in {lower}, {upper}"
        if lower:
            return f">= {self.ge}" if self.ge is not None else f"> {self.gt}"
        return f"<= {self.le}" if self.le is not None else f"< {self.lt}"


@dataclass(frozen=True)
class Fixed:
    """A value the dataset schema fixes (a shape in ``zstl.schema.keys``): params may only repeat it."""

    value: int

    def check(self, name: str, value: int) -> None:
        require(value == self.value, f"{name} is fixed by the dataset schema (zstl.schema.keys) at {self.value}, got {value}")


@dataclass(frozen=True)
class NonEmpty:
    """A string with a non-blank character, or a mapping with an entry."""

    def check(self, name: str, value: str | dict) -> None:
        require(bool(value.strip() if isinstance(value, str) else value), f"{name} must not be empty")


@dataclass(frozen=True)
class ModalityPair:
    """A pair key ``a-b`` of two different modalities (``zstl.schema.modalities``)."""

    def check(self, name: str, value: str) -> None:
        try:
            split_pair(value)
        except ValueError as exc:
            raise ConfigError(f"{name} {exc}") from None


Count = Annotated[int, Bound(ge=1)]
NonNegativeInt = Annotated[int, Bound(ge=0)]
# numpy takes seeds below 2**32, and training adds the epoch and the rank to the seed.
Seed = Annotated[int, Bound(ge=0, le=2**31 - 1)]


def Upto(limit: int, lowest: int = 1) -> Any:  # noqa: N802 (a type, as Count is)
    """An int in [lowest, limit]: sizes that set memory, disk or time are bounded before work starts."""
    return Annotated[int, Bound(ge=lowest, le=limit)]


Positive = Annotated[float, Bound(gt=0)]
NonNegative = Annotated[float, Bound(ge=0.0)]
Fraction = Annotated[float, Bound(ge=0.0, le=1.0)]
Dropout = Annotated[float, Bound(ge=0.0, le=0.9)]
PairWeights = dict[Annotated[str, ModalityPair()], NonNegative]


def _coerce(name: str, tp: Any, value: Any) -> Any:
    """Check ``value`` against the declaration ``tp`` of key ``name``; build nested sections."""
    origin = typing.get_origin(tp)
    if origin is Annotated:
        base, *checks = typing.get_args(tp)
        value = _coerce(name, base, value)
        for check in checks:
            check.check(name, value)
        return value
    if origin in (typing.Union, types.UnionType):
        return _optional(name, tp, value)
    if origin is Literal:
        choices = list(typing.get_args(tp))
        require(isinstance(value, str) and value in choices, f"{name} must be one of {choices}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        return build_section(tp, _mapping(name, value), prefix=f"{name}.")
    if origin is dict:
        key_tp, value_tp = typing.get_args(tp)
        items = _mapping(name, value).items()
        return {_coerce(f"{name} key", key_tp, k): _coerce(f"{name}.{k}", value_tp, v) for k, v in items}
    return _scalar(name, tp, value)


def _optional(name: str, tp: Any, value: Any) -> Any:
    args = typing.get_args(tp)
    if value is None and type(None) in args:
        return None
    (inner,) = [a for a in args if a is not type(None)]
    return _coerce(name, inner, value)


def _mapping(name: str, value: Any) -> dict[Any, Any]:
    require(isinstance(value, dict), f"{name} must be a mapping, got {type(value).__name__}")
    return value


def _scalar(name: str, tp: type, value: Any) -> Any:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is bool:
        require(isinstance(value, bool), f"{name} must be true or false, got {value!r}")
    elif tp is int:
        require(number and isinstance(value, int), f"{name} must be an integer, got {value!r}")
    elif tp is float:
        require(number and math.isfinite(value), f"{name} must be a finite number, got {value!r}")
        return float(value)
    elif tp is str:
        require(isinstance(value, str), f"{name} must be a string, got {value!r}")
    else:
        raise TypeError(f"{name}: no check for fields of type {tp!r}")
    return value


def build_section(cls: type, raw: dict[Any, Any], prefix: str = "") -> Any:
    """A section from its mapping: every declared key present, no other, each value checked."""
    hints = typing.get_type_hints(cls, include_extras=True)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [f"{prefix}{k}" for k in raw if k not in names]
    require(not unknown, f"unknown key(s) in params: {', '.join(unknown)}")
    missing = [f"{prefix}{k}" for k in names if k not in raw]
    require(not missing, f"missing key(s) in params: {', '.join(missing)}")
    return cls(**{k: _coerce(prefix + k, hints[k], raw[k]) for k in names})
