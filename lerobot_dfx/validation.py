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
import os
import tempfile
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


def unwritable(folder: str | Path) -> str | None:
    """Why `folder` cannot be created (or written into, if it exists), or None when it can. Asks the OS, by
    creating and removing an empty probe folder in the nearest existing ancestor: only the OS knows read-only
    mounts, virtual file systems (/proc, /sys) and permissions (os.access knows no mounts and says yes to root)."""
    ancestor = Path(folder).expanduser()
    while not (ancestor.exists() or ancestor.is_symlink()) and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"{ancestor} is {'a file' if ancestor.is_file() else 'not a folder'}"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".lerobot-dfx-write-check-", dir=ancestor))
    except OSError as err:
        return f"nothing can be created in {os.path.abspath(ancestor)} ({err.strerror})"
    return None


def output_folder(obj, name: str, path: str | Path | None = None) -> None:
    """An output folder (the field's value, or `path` derived from it; empty: unset) that is not an existing file
    and can be created and written into: refused now, before anything is computed or written."""
    value = getattr(obj, name)
    path = value if path is None else str(path)
    if not path:
        return
    if Path(path).expanduser().is_file():
        raise FieldError(name, path, "a folder to write into, not an existing file")
    if (why := unwritable(path)) is not None:
        raise FieldError(name, path, f"a folder that can be created and written into; {why}")


def output_file(obj, name: str) -> None:
    """An output file path (empty: unset) that is not an existing folder and can be written (its folder created)."""
    value = getattr(obj, name)
    if not value:
        return
    path = Path(value).expanduser()
    if path.is_dir():
        raise FieldError(name, value, "a file to write, not an existing folder")
    if path.is_file() and not os.access(path, os.W_OK):
        raise FieldError(name, value, "a file that can be written; this one is read-only")
    if (why := unwritable(path.parent)) is not None:
        raise FieldError(name, value, f"a file that can be written; {why}")


# The older names, for the configs that still call them.
not_a_file, not_a_folder = output_folder, output_file


def existing_file(obj, name: str, what: str = "file") -> None:
    """An input file path that exists and is a file (empty: unset)."""
    value = getattr(obj, name)
    if value and not Path(value).expanduser().is_file():
        state = "a folder" if Path(value).expanduser().is_dir() else "missing"
        raise FieldError(name, value, f"an existing {what} (this path is {state})")


def _parse_config(path: Path):
    """JSON for a .json file, YAML otherwise (YAML reads JSON too)."""
    import json

    import yaml

    text = path.read_text(encoding="utf-8")
    return json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)


def _syntax_problem(err: Exception) -> str:
    """What a YAML / JSON parser objected to, in one line (draccus wraps its parser's error: unwrap it)."""
    import json

    import yaml

    cause = err.__cause__ if err.__cause__ is not None and not isinstance(err, json.JSONDecodeError | yaml.YAMLError) \
        else err
    if isinstance(cause, json.JSONDecodeError):
        return f"not valid JSON ({cause.msg}, line {cause.lineno} column {cause.colno})"
    if isinstance(cause, yaml.YAMLError):
        mark = getattr(cause, "problem_mark", None)
        where = f", line {mark.line + 1}" if mark is not None else ""
        return f"not valid YAML ({getattr(cause, 'problem', None) or cause}{where})"
    return f"not valid ({type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''})"


def config_mapping(path: str | Path, keys: Iterable[str], what: str = "", load=None) -> dict:
    """The mapping a config file (YAML, or JSON for .json) holds, or one ConfigError naming the file: missing, a
    folder, unreadable, not UTF-8 text, not valid YAML / JSON, or not a mapping (a list, a scalar, an empty file).
    `keys`: the fields the mapping may hold (named in the error); `what`: the file's role ("config file");
    `load(path)`: another parser (draccus's, for --config_path)."""
    path = Path(path).expanduser()
    where = f"{what} {path}" if what else str(path)
    if not path.exists():
        raise ConfigError(f"{where} does not exist; expected an existing YAML or JSON file")
    if path.is_dir():
        raise ConfigError(f"{where} is a folder; expected a YAML or JSON file")
    try:
        data = (load or _parse_config)(path)
    except OSError as err:
        raise ConfigError(f"{where} cannot be read ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{where} is not a text file ({err.reason} at byte {err.start})") from None
    except Exception as err:  # the parsers' syntax errors have many types
        if isinstance(err.__cause__, UnicodeDecodeError):
            raise ConfigError(f"{where} is not a text file ({err.__cause__.reason})") from None
        raise ConfigError(f"{where}: {_syntax_problem(err)}") from None
    keys = list(keys)
    expected = f"expected a mapping with keys {', '.join(keys[:8])}{', ...' if len(keys) > 8 else ''}"
    if not isinstance(data, dict):
        got = "an empty file" if data is None else type(data).__name__
        raise ConfigError(f"{where}: {expected}; got {got}")
    return data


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
