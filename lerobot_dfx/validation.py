"""Checks of config fields, for each config's own `__post_init__` (validation lives with the config that defines
the field; this module only words the errors alike).

Every check raises a `FieldError`: one line naming the field, the value and what is allowed. Under the CLI the
field's full path is known (draccus reports where a nested config failed), so the CLI prefixes it:
`--agent.lr=0.0: must be a finite number > 0`.

    def __post_init__(self):
        positive(self, "lr", "tau")            # finite and > 0
        at_least(self, "batch_size", 1)        # an integer >= 1
        in_range(self, "gamma", 0, 1, low_open=True)   # 0 < gamma <= 1
        one_of(self, "activation", ("tanh", "relu"))
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

from lerobot_dfx.errors import ConfigError


class FieldError(ConfigError):
    """A config field with a value outside what it allows."""

    def __init__(self, field: str, value, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(self.message())

    def message(self, prefix: str = "") -> str:
        return f"{prefix}{self.field}={self.value!r}: must be {self.allowed}"


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def finite(obj, *names: str) -> None:
    """Each field a finite number (no NaN, no infinity)."""
    for name in names:
        value = getattr(obj, name)
        if not _is_number(value) or not math.isfinite(value):
            raise FieldError(name, value, "a finite number")


def positive(obj, *names: str) -> None:
    """Each field a finite number > 0."""
    for name in names:
        value = getattr(obj, name)
        if not _is_number(value) or not math.isfinite(value) or value <= 0:
            raise FieldError(name, value, "a finite number > 0")


def at_least(obj, name: str, low: float, *, integer: bool = True, none_ok: bool = False) -> None:
    """The field >= low (an integer unless integer=False; None allowed with none_ok)."""
    value = getattr(obj, name)
    if value is None and none_ok:
        return
    kind = "an integer" if integer else "a finite number"
    ok = _is_number(value) and math.isfinite(value) and value >= low and (not integer or float(value).is_integer())
    if not ok:
        raise FieldError(name, value, f"{kind} >= {low}" + (" or null" if none_ok else ""))


def in_range(obj, name: str, low: float, high: float, *, low_open: bool = False, high_open: bool = False) -> None:
    """low <= field <= high, with either end open."""
    value = getattr(obj, name)
    ok = _is_number(value) and math.isfinite(value)
    ok = ok and (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
    if not ok:
        interval = f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
        raise FieldError(name, value, f"a number in {interval}")


def one_of(obj, name: str, allowed: Iterable) -> None:
    value, allowed = getattr(obj, name), tuple(allowed)
    if value not in allowed:
        raise FieldError(name, value, "one of " + ", ".join(repr(a) for a in allowed))


def not_a_file(obj, name: str) -> None:
    """An output folder path that is not an existing file (empty: unset)."""
    value = getattr(obj, name)
    if value and Path(value).expanduser().is_file():
        raise FieldError(name, value, "a folder to write into, not an existing file")


def not_a_folder(obj, name: str) -> None:
    """An output file path that is not an existing folder (empty: unset)."""
    value = getattr(obj, name)
    if value and Path(value).expanduser().is_dir():
        raise FieldError(name, value, "a file to write, not an existing folder")
