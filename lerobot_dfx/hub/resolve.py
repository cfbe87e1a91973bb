"""One resolver for "a local folder or a Hub id": every policy lerobot-dfx loads (a base, a finetuned policy) comes
through `resolve_folder`. A Hub id is fetched with huggingface_hub's `snapshot_download`, whose cache serves it
offline (HF_HUB_OFFLINE=1); the errors say how to use a local folder or the cache instead.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from lerobot_dfx.errors import CheckpointError

HUB_ID = re.compile(r"[A-Za-z0-9][\w.-]*/[\w.-]+")
# What a policy folder holds (JSON configs and processors, safetensors weights, the model card); never pickles.
POLICY_PATTERNS = ["*.json", "*.safetensors", "*.md"]
HUB_KWARGS = ("cache_dir", "force_download", "token", "local_files_only")


def is_hub_id(value: str | os.PathLike) -> bool:
    """'user/name' (not a relative path like './x/y' or an existing file)."""
    text = str(value)
    return bool(HUB_ID.fullmatch(text)) and not text.startswith(".") and not Path(text).exists()


def resolve_folder(path_or_repo_id: str | os.PathLike, revision: str | None = None, *,
                   missing: str = "policy folder", flag: str = "--policy.path=<folder>", **hub_kwargs) -> Path:
    """A local folder for a directory or a Hub id. missing: what the folder is, for the error when it is neither;
    flag: the option that takes a local folder instead, for the offline error. hub_kwargs: cache_dir,
    force_download, token, local_files_only (LeRobot's from_pretrained passes these)."""
    path = Path(path_or_repo_id).expanduser()
    if path.is_dir():
        return path
    if not is_hub_id(path_or_repo_id):
        raise CheckpointError(f"{missing} {str(path_or_repo_id)!r} does not exist; expected a folder written by "
                              "`lerobot-dfx pretrain` or `finetune` (config.json, model.safetensors, "
                              "policy_preprocessor.json, ...) or a hub id like 'user/name'")
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError

    kwargs = {k: v for k, v in hub_kwargs.items() if k in HUB_KWARGS and v is not None}
    try:
        return Path(snapshot_download(repo_id=str(path_or_repo_id), revision=revision, allow_patterns=POLICY_PATTERNS,
                                      **kwargs))
    except (LocalEntryNotFoundError, OSError) as err:
        raise CheckpointError(
            f"cannot reach the Hugging Face Hub for {str(path_or_repo_id)!r} and it is not in the local cache "
            f"({type(err).__name__}). Offline, either pass a local directory ({flag}) or download it once "
            f"on a networked machine with `hf download {path_or_repo_id}`, copy the cache "
            "(~/.cache/huggingface/hub) here and set HF_HUB_OFFLINE=1."
        ) from err
    except HfHubHTTPError as err:
        raise CheckpointError(f"hub repository {str(path_or_repo_id)!r} could not be fetched: {err}") from err


def hub_file(repo_id: str, filename: str) -> Path | None:
    """One file of a Hub repository (from the cache offline), or None when it cannot be had."""
    from huggingface_hub import hf_hub_download

    try:
        return Path(hf_hub_download(repo_id=repo_id, filename=filename))
    except Exception:  # offline, not found, no access: as far as we can tell, there is no such file
        return None
