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
        require(self, "horizon", self.horizon % 4 == 0, "a multiple of 4")   # any other (cross-field) rule

A config changed after it was made (`cfg.lr = 0`) is not re-checked by Python; `recheck(cfg)` runs every
`__post_init__` again, nested configs first, naming a nested field by its path.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

from lerobot_dfx.errors import ConfigError


class FieldError(ConfigError):
    """A config field with a value outside what it allows."""

    def __init__(self, field: str, value, allowed: str, *, text: str | None = None):
        """`text`: the whole message after the field path, for an older wording that tests and users match
        (it starts with the field's name, e.g. "mode must be one of off, spawn; got 'x'")."""
        self.field, self.value, self.allowed, self.text = field, value, allowed, text
        super().__init__(self.message())

    def message(self, prefix: str = "") -> str:
        if self.text is not None:
            return f"{prefix}{self.text}"
        return f"{prefix}{self.field}={self.value!r}: must be {self.allowed}"

    def nested(self, prefix: str) -> FieldError:
        """The same error named by its path from an outer config (prefix 'model.')."""
        text = None if self.text is None else prefix + self.text
        return FieldError(prefix + self.field, self.value, self.allowed, text=text)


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


def non_negative(obj, *names: str) -> None:
    """Each field a finite number >= 0."""
    for name in names:
        value = getattr(obj, name)
        if not _is_number(value) or not math.isfinite(value) or value < 0:
            raise FieldError(name, value, "a finite number >= 0")


def non_empty(obj, *names: str) -> None:
    """Each field a non-empty string."""
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, str) or not value.strip():
            raise FieldError(name, value, "a non-empty string")


def require(obj, name: str, ok: bool, allowed: str) -> None:
    """Any other rule (often across fields): FieldError naming the field unless ok."""
    if not ok:
        raise FieldError(name, getattr(obj, name), allowed)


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


def existing_file(obj, name: str, what: str = "file") -> None:
    """An input file path that exists and is a file (empty: unset)."""
    value = getattr(obj, name)
    if value and not Path(value).expanduser().is_file():
        state = "a folder" if Path(value).expanduser().is_dir() else "missing"
        raise FieldError(name, value, f"an existing {what} (this path is {state})")


def recheck(cfg, prefix: str = "") -> None:
    """Run the `__post_init__` checks of cfg and of every dataclass config inside it again (nested first)."""
    import dataclasses

    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            recheck(value, f"{prefix}{f.name}.")
    post_init = getattr(cfg, "__post_init__", None)
    if post_init is None:
        return
    try:
        post_init()
    except FieldError as err:
        raise (err.nested(prefix) if prefix else err) from None
