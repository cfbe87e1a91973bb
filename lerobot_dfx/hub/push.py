"""`lerobot-dfx push`: upload a finetuned policy folder (or any LeRobot policy folder) to the Hugging Face Hub.

    lerobot-dfx push --folder=outputs/finetune/pusht_dfexpense_s0 --repo_id=user/pusht_dsrl [--private=true]

The token comes from `--token`, else `HF_TOKEN`, else the one `hf auth login` saved; it is passed to
huggingface_hub only, never printed and never written into the folder. Uploaded: JSON, safetensors, Markdown,
PNG, JSONL and CSV files (config, weights, processors, base/, model card, learning curve, metrics).
"""

from __future__ import annotations

import fnmatch
import logging
from dataclasses import dataclass
from pathlib import Path

from lerobot_dfx.errors import DfxError
from lerobot_dfx.hub.resolve import HUB_ID
from lerobot_dfx.validation import non_empty, require

log = logging.getLogger(__name__)

ALLOW_PATTERNS = ["*.json", "*.safetensors", "*.md", "*.png", "*.jsonl", "*.csv"]
# Resume state stays local, and so do the trackers' files (W&B's run metadata names the host, the user, the command),
# the run's local record (run_config.json and summary.json hold its paths and tracker run; train_config.json is the
# shareable config) and, when the run folder itself is pushed, its best/ policy (pushed on its own, or not).
IGNORE_PATTERNS = ["*.tmp", ".cache/*", "*/.cache/*", ".git/*", "*.log", "checkpoints/*", "shards/*", "wandb/*",
                   "tensorboard/*", "run_config.json", "summary.json", "best/*"]
TOKEN_HELP = ("log in with `hf auth login` (or set HF_TOKEN=<token>) using a token with write access from "
              "https://huggingface.co/settings/tokens")


class HubError(DfxError):
    """The Hub could not be reached, refused the upload, or no credentials were found."""


@dataclass
class PushConfig:
    # The folder to upload: a `lerobot-dfx finetune` run folder (config.json, model.safetensors, base/, README.md).
    folder: str = ""
    # Hub repository to create or update: "user/name" or "org/name".
    repo_id: str = ""
    # Create the repository as private. Applies when the repo is created; an existing repo keeps its visibility.
    private: bool = False
    # Branch to push to (created if missing); empty: the default branch (main).
    revision: str | None = None
    # Commit message of the upload.
    commit_message: str = "Upload lerobot-dfx finetuned policy"
    # Hub token. Prefer leaving this empty: HF_TOKEN or the `hf auth login` token is used (a token on the command
    # line ends up in shell history).
    token: str | None = None

    def __post_init__(self):
        # Empty folder and repo_id are the defaults; push_folder names them when they are missing.
        require(self, "folder", not (self.folder and Path(self.folder).expanduser().is_file()),
                "a policy folder to upload, not a file")
        require(self, "repo_id", not self.repo_id or HUB_ID.fullmatch(self.repo_id) is not None,
                "'user/name' or 'org/name'")
        require(self, "revision", self.revision is None or bool(self.revision.strip()),
                "a branch name, or null for the default branch")
        non_empty(self, "commit_message")


def files_to_upload(folder: str | Path) -> list[str]:
    """The folder's files (relative POSIX paths) that an upload sends, by ALLOW_PATTERNS and IGNORE_PATTERNS."""
    folder = Path(folder)
    out = []
    for f in sorted(folder.rglob("*")):
        if not f.is_file():
            continue
        rel = f.relative_to(folder).as_posix()
        if any(fnmatch.fnmatch(rel, p) for p in ALLOW_PATTERNS) and not any(fnmatch.fnmatch(rel, p) for p in IGNORE_PATTERNS):
            out.append(rel)
    return out


def _check_folder(folder: Path) -> None:
    if not folder.is_dir():
        raise HubError(f"folder {str(folder)!r} does not exist; pass --folder=<a lerobot-dfx finetune run folder>")
    missing = [n for n in ("config.json", "model.safetensors") if not (folder / n).is_file()]
    if missing:
        raise HubError(f"{folder} is not a LeRobot policy folder: {', '.join(missing)} missing")


def resolve_token(token: str | None = None) -> str:
    if token:
        return token
    from huggingface_hub import get_token

    found = get_token()
    if not found:
        raise HubError(f"no Hugging Face token found: {TOKEN_HELP}")
    return found


def _http_error(err, repo_id: str) -> HubError:
    status = getattr(getattr(err, "response", None), "status_code", None)
    if status == 401:
        return HubError(f"the Hub rejected the token (401 Unauthorized) for {repo_id}: {TOKEN_HELP}")
    if status == 403:
        return HubError(f"the token may not write to {repo_id} (403 Forbidden): use a token with write access to "
                        f"the '{repo_id.split('/')[0]}' namespace, or push to your own namespace")
    return HubError(f"the Hub refused the upload to {repo_id} (HTTP {status}): {err}")


def push_folder(folder: str | Path, repo_id: str, *, private: bool = False, revision: str | None = None,
                commit_message: str = PushConfig.commit_message, token: str | None = None, api=None) -> str:
    """Create `repo_id` if needed (exist_ok, with `private`) and upload the folder's policy files; returns the URL of
    the commit (or of the repo). `api` is an `huggingface_hub.HfApi` (made here when None)."""
    from huggingface_hub import constants
    from huggingface_hub.errors import HfHubHTTPError, OfflineModeIsEnabled

    folder = Path(folder)
    _check_folder(folder)
    if not HUB_ID.fullmatch(repo_id or ""):
        raise HubError(f"repo_id must look like 'user/name' or 'org/name', got {repo_id!r}")
    if constants.is_offline_mode():
        raise HubError("huggingface_hub is in offline mode (HF_HUB_OFFLINE=1): unset HF_HUB_OFFLINE to push")
    token = resolve_token(token)
    if api is None:
        from huggingface_hub import HfApi

        api = HfApi()
    files = files_to_upload(folder)
    try:
        repo_url = api.create_repo(repo_id, private=private, exist_ok=True, repo_type="model", token=token)
        if revision:
            api.create_branch(repo_id, branch=revision, exist_ok=True, repo_type="model", token=token)
        commit = api.upload_folder(repo_id=repo_id, folder_path=str(folder), repo_type="model", revision=revision,
                                   commit_message=commit_message, allow_patterns=ALLOW_PATTERNS,
                                   ignore_patterns=IGNORE_PATTERNS, token=token)
    except OfflineModeIsEnabled as err:
        raise HubError("huggingface_hub is in offline mode (HF_HUB_OFFLINE=1): unset HF_HUB_OFFLINE to push") from err
    except HfHubHTTPError as err:
        raise _http_error(err, repo_id) from err
    except Exception as err:
        import httpx

        if isinstance(err, httpx.TransportError | OSError | ConnectionError):
            raise HubError(f"cannot reach the Hugging Face Hub ({type(err).__name__}: {err}); check the network "
                           "connection (or HF_ENDPOINT / proxy settings) and retry") from err
        raise
    url = getattr(commit, "commit_url", None) or str(getattr(repo_url, "url", repo_url) or f"https://huggingface.co/{repo_id}")
    log.info("pushed %d files of %s to %s", len(files), folder, url)
    return url


def push(cfg: PushConfig, api=None) -> str:
    return push_folder(cfg.folder, cfg.repo_id, private=cfg.private, revision=cfg.revision,
                       commit_message=cfg.commit_message, token=cfg.token, api=api)
