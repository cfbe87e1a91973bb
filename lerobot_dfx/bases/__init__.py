"""Bases shipped with the package, so that the main job needs no pretraining on a fresh machine.

`two_route/` is the built-in task's base exactly as `lerobot-dfx demos` + `lerobot-dfx pretrain` make it with their
defaults (200 expert demos, 3,000 BC steps; `pretrain_summary.json` has its config and loss curve, `README.md` its
measured success). The finetune command copies it into `config_types.BUILTIN_BASE` when that folder is missing,
where `lerobot-dfx pretrain` writes a re-made one (`--overwrite=true`). SHA256SUMS lists the files' hashes, checked
before anything is copied, so a damaged install fails here, naming the file, instead of finetuning a broken base.
Re-made on a CPU with other vector units, a base is not bit-identical (rounding), only as good:
tests/test_shipped_base.py checks both its config and, in a slow test, its success against a re-made one.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from lerobot_dfx.errors import DfxError

SHIPPED = Path(__file__).parent
SUMS = "SHA256SUMS"


class ShippedBaseError(DfxError):
    """A shipped base's files do not match its SHA256SUMS."""


def shipped_base(name: str = "two_route") -> Path:
    return SHIPPED / name


def recorded_sums(folder: Path) -> dict[str, str]:
    """{file name: sha256} from the folder's SHA256SUMS (`sha256sum` format)."""
    lines = (folder / SUMS).read_text().splitlines()
    return {name.lstrip("*"): digest for digest, name in (line.split(maxsplit=1) for line in lines if line.strip())}


def check_sums(folder: Path) -> dict[str, bytes]:
    """Every file SHA256SUMS names, read once and checked against its recorded hash: {file name: its bytes}."""
    files = {}
    for name, digest in recorded_sums(folder).items():
        path = folder / name
        data = path.read_bytes() if path.is_file() else None
        if data is None or hashlib.sha256(data).hexdigest() != digest:
            raise ShippedBaseError(f"{path}: {'missing' if data is None else 'sha256 differs from ' + SUMS}; "
                                   f"reinstall lerobot-dfx, or make the base with `lerobot-dfx pretrain`")
        files[name] = data
    return files


def install_shipped_base(dest: str | Path, name: str = "two_route") -> bool:
    """Copy the shipped base `name` into dest, all its files checked against SHA256SUMS before any is written;
    False where it is not shipped."""
    src = shipped_base(name)
    if not (src / SUMS).is_file():
        return False
    files = check_sums(src)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for file, data in files.items():
        (dest / file).write_bytes(data)
    return True
