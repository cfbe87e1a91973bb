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
import shutil
from pathlib import Path

from lerobot_dfx.errors import DfxError

SHIPPED = Path(__file__).parent
SUMS = "SHA256SUMS"


class ShippedBaseError(DfxError):
    """A shipped base's files do not match its SHA256SUMS."""


def shipped_base(name: str = "two_route") -> Path:
    return SHIPPED / name


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def recorded_sums(folder: Path) -> dict[str, str]:
    """{file name: sha256} from the folder's SHA256SUMS (`sha256sum` format)."""
    lines = (folder / SUMS).read_text().splitlines()
    return {name.lstrip("*"): digest for digest, name in (line.split(maxsplit=1) for line in lines if line.strip())}


def check_sums(folder: Path) -> None:
    """Every file SHA256SUMS names is there with its recorded hash."""
    for name, digest in recorded_sums(folder).items():
        path = folder / name
        if not path.is_file() or sha256(path) != digest:
            raise ShippedBaseError(f"{path}: {'missing' if not path.is_file() else 'sha256 differs from ' + SUMS}; "
                                   f"reinstall lerobot-dfx, or make the base with `lerobot-dfx pretrain`")


def install_shipped_base(dest: str | Path, name: str = "two_route") -> bool:
    """Copy the shipped base `name` into dest, its files checked against SHA256SUMS first; False where it is not
    shipped."""
    src = shipped_base(name)
    if not (src / SUMS).is_file():
        return False
    check_sums(src)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for file in recorded_sums(src):
        shutil.copyfile(src / file, dest / file)
    return True
