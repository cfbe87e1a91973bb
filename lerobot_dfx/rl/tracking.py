"""Experiment tracking of a finetune run, the way `lerobot-train` does it: Weights & Biases (`--wandb.enable=true`,
the fields of LeRobot's `WandBConfig`) and, with no account needed, TensorBoard (`--tensorboard.enable=true`).

Both get every metrics row as it is written to metrics.jsonl: its numeric columns under the same names, at
step = env_steps; W&B also gets the run config (run_config.json). W&B writes its run files under <run>/wandb/ and
TensorBoard its event files under <run>/tensorboard/. A resumed run (`--resume=true`) continues the same W&B run:
its id is kept in the checkpoint (and `--wandb.run_id` picks one); TensorBoard hides the events that the crashed run
logged after the checkpoint (SummaryWriter's purge_step), since the resumed run makes those rows again; W&B keeps
the first values it got for those steps (a W&B run's steps only go forward).

Neither library is imported unless enabled: they cost seconds to import, and they are an optional extra
(`pip install 'lerobot-dfx[tracking]'`). Nothing secret is logged: W&B reads its key from `wandb login` or
WANDB_API_KEY itself; neither is ever a config field or part of what is logged.

A W&B server that cannot be reached at the end of a run never holds it: `close()` waits at most
`--wandb.finish_timeout_s` for the upload (wandb's own finish_timeout), then warns and leaves the rest in the run's
files for `wandb sync`. TensorBoard writes local files only.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from lerobot_dfx.errors import ConfigError
from lerobot_dfx.validation import FieldError, non_empty, not_a_file, one_of, positive, require

log = logging.getLogger(__name__)

WANDB_MODES = ("online", "offline", "disabled")
# wandb's own rules (wandb_settings.validate_project / validate_run_id), checked before the run starts.
PROJECT_RESERVED = "/\\#?%:"
RUN_ID_RESERVED = ":;,#?/'"
TAG_LENGTH = 64  # wandb rejects longer tags (LeRobot's cfg_to_group truncates them the same way)


def _installed(module: str) -> None:
    """Checked when the config is made: a missing package is found before the run, not at its first evaluation."""
    if importlib.util.find_spec(module) is None:
        raise FieldError("enable", True, f"false unless {module} is installed (pip install 'lerobot-dfx[tracking]')")


@dataclass
class WandBConfig:
    """LeRobot's `lerobot.configs.default.WandBConfig` fields (so `--wandb.*` reads as in `lerobot-train`), with
    checks. Mirrored, not imported: lerobot.configs.default pulls in torchvision, ~6 s at every CLI start. No
    `disable_artifact`: a finetune run uploads no checkpoint artifacts."""

    enable: bool = False
    project: str = "lerobot-dfx"
    entity: str | None = None
    notes: str | None = None
    # The W&B run to log into; null: a new run, or on --resume=true the run's own (kept in its checkpoint).
    run_id: str | None = None
    # 'online', 'offline' (run files only, `wandb sync <run>/wandb/offline-run-*` uploads them) or 'disabled';
    # null: wandb's own choice (WANDB_MODE, else online).
    mode: str | None = None
    # Tag the run with its algorithm, exploration, task and seed (as LeRobot tags policy, dataset, env and seed).
    add_tags: bool = True
    # The most seconds the end of the run waits for W&B to take its last data (wandb's finish_timeout; its default,
    # 0, waits forever); what is left stays in <run>/wandb/ for `wandb sync`. Not a LeRobot field.
    finish_timeout_s: float = 30.0

    def __post_init__(self):
        if self.mode is not None:
            one_of(self, "mode", WANDB_MODES)
        non_empty(self, "project")
        positive(self, "finish_timeout_s")  # 0 is wandb's "wait forever"
        require(self, "project", len(self.project) <= 128 and not set(self.project) & set(PROJECT_RESERVED),
                f"a W&B project name: at most 128 characters, none of {PROJECT_RESERVED}")
        if self.entity is not None:
            non_empty(self, "entity")
        if self.run_id is not None:
            require(self, "run_id", isinstance(self.run_id, str) and bool(self.run_id)
                    and self.run_id == self.run_id.strip() and not set(self.run_id) & set(RUN_ID_RESERVED),
                    f"a W&B run id: not empty, no surrounding spaces, none of {RUN_ID_RESERVED}, or null")
        if self.enable:
            _installed("wandb")


@dataclass
class TensorBoardConfig:
    enable: bool = False
    # Folder of the event files (default: <run>/tensorboard); `tensorboard --logdir=<it>` shows them.
    log_dir: str = ""

    def __post_init__(self):
        not_a_file(self, "log_dir")
        if self.enable:
            _installed("tensorboard")


def run_trackers(cfg, run_dir: Path, run_config: dict, rows: list[dict], run_id: str) -> Trackers:
    """The trackers of a finetune run (cfg: a FinetuneConfig); rows: a resumed run's restored rows; run_id: the W&B
    run id its checkpoint kept ('' for none)."""
    tags = [f"algo:{cfg.algo}", f"exploration:{cfg.method}", f"task:{cfg.task}", f"seed:{cfg.seed}"]
    return Trackers(cfg.wandb, cfg.tensorboard, run_dir, run_config, name=run_dir.name, tags=tags,
                    resume_step=int(rows[-1]["env_steps"]) if rows else None, run_id=run_id or None)


def scalars(row: dict) -> dict[str, float]:
    """The numeric columns of a metrics row (what both trackers can plot)."""
    return {k: v for k, v in row.items() if isinstance(v, int | float)}


class Trackers:
    """The enabled trackers of one run (none: every method returns at once).

    resume_step: the env steps of the last row a resumed run restored (rows after it are made again); run_id: the
    W&B run to continue. `wandb_run_id` is the W&B run's id once started (the trainer checkpoints it)."""

    def __init__(self, wandb_cfg: WandBConfig, tb_cfg: TensorBoardConfig, run_dir: Path, run_config: dict, *,
                 name: str, tags: list[str], resume_step: int | None = None, run_id: str | None = None):
        self.wandb = self.writer = None
        self.wandb_run_id = run_id
        if wandb_cfg.enable:
            self.wandb = start_wandb(wandb_cfg, run_dir, run_config, name=name, tags=tags,
                                     run_id=wandb_cfg.run_id or run_id, resumed=resume_step is not None)
            self.wandb_run_id = self.wandb.id
        if tb_cfg.enable:
            from torch.utils.tensorboard import SummaryWriter

            folder = Path(tb_cfg.log_dir).expanduser() if tb_cfg.log_dir else run_dir / "tensorboard"
            # purge_step: TensorBoard hides the crashed run's events from this step on (the resumed run remakes them)
            self.writer = SummaryWriter(str(folder), purge_step=None if resume_step is None else resume_step + 1)

    def log(self, row: dict) -> None:
        values, step = scalars(row), int(row["env_steps"])
        if self.wandb is not None:
            self.wandb.log(values, step=step)
        if self.writer is not None:
            for key, value in values.items():
                self.writer.add_scalar(key, value, global_step=step)
            self.writer.flush()  # evaluations are minutes apart: the curves are current in TensorBoard at once

    def close(self, failed: bool = False) -> None:
        if self.wandb is not None:
            run, self.wandb = self.wandb, None
            try:
                run.finish(exit_code=1 if failed else 0)
            except TimeoutError:  # finish_timeout_raises: wandb's own notice is silenced (silent=True)
                log.warning("W&B: run %s did not finish uploading within %g s; upload the rest with `wandb sync %s`",
                            run.id, run.settings.finish_timeout, Path(run.dir).parent)
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def finish_timeout(wandb, seconds: float) -> dict:
    """wandb.Settings bounding run.finish(): a server gone at the end of the run holds it that long, not forever.
    An older wandb has no such setting (its Settings refuse unknown fields; 0.27.2 has it): finish waits as before."""
    if "finish_timeout" not in wandb.Settings.model_fields:
        log.warning("W&B: wandb %s has no finish_timeout setting: a server that cannot be reached at the end of the "
                    "run can hold it (a newer wandb bounds that wait)", wandb.__version__)
        return {}
    return {"finish_timeout": seconds, "finish_timeout_raises": True}


LOCAL_WANDB_MODES = ("offline", "disabled", "dryrun")
REACH_TIMEOUT_S = 5.0  # the TCP connect to the W&B server before wandb.init, which can hang on an unreachable one
PROXY_VARIABLES = ("HTTPS_PROXY", "https_proxy", "HTTP_PROXY", "http_proxy", "ALL_PROXY", "all_proxy")


def wandb_online(cfg: WandBConfig) -> bool:
    """Whether the run talks to a W&B server (the flag, else WANDB_MODE, else online)."""
    return (cfg.mode or os.environ.get("WANDB_MODE") or "online") not in LOCAL_WANDB_MODES


def check_wandb_server(timeout_s: float = REACH_TIMEOUT_S) -> None:
    """ConfigError, within timeout_s, when the W&B server (WANDB_BASE_URL, default api.wandb.ai) takes no TCP
    connection: wandb.init itself waits on such a server for many minutes, whatever its init_timeout. Skipped behind a
    proxy (the proxy, not this machine, reaches the server)."""
    import socket
    from urllib.parse import urlparse

    if any(os.environ.get(v) for v in PROXY_VARIABLES):
        return
    url = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai"))
    port = url.port or (443 if url.scheme == "https" else 80)
    try:
        socket.create_connection((url.hostname, port), timeout=timeout_s).close()
    except OSError as err:
        raise ConfigError(f"--wandb: the W&B server {url.geturl()} cannot be reached ({err.strerror or err}); pass "
                          "--wandb.mode=offline (then `wandb sync <run>/wandb`) or check the network") from None


def start_wandb(cfg: WandBConfig, run_dir: Path, run_config: dict, *, name: str, tags: list[str],
                run_id: str | None, resumed: bool):
    """wandb.init as LeRobot's WandBLogger calls it: the run folder as dir, the config, resume='allow' with the
    kept id (a run resumed offline, or that never reached the server, is created rather than refused)."""
    import wandb

    online = wandb_online(cfg)  # the server was checked before the run began (check_wandb_server)
    try:
        run = wandb.init(
            id=run_id, project=cfg.project, entity=cfg.entity, name=name, notes=cfg.notes,
            tags=[t[:TAG_LENGTH] for t in tags] if cfg.add_tags else None, dir=str(run_dir), config=run_config,
            job_type="finetune", resume="allow" if (resumed or run_id) else None, mode=cfg.mode, save_code=False,
            # console='off': no wrapping of the process's stdout/stderr (tqdm's bars, the CLI's own output);
            # offline, finish writes local files only, which no timeout should cut short
            settings=wandb.Settings(silent=True, console="off",
                                    **(finish_timeout(wandb, cfg.finish_timeout_s) if online else {})),
        )
    except wandb.errors.Error as err:  # no login, an unknown entity, no network: one line, not wandb's traceback
        raise ConfigError(f"--wandb: W&B could not start the run ({err}); log in (`wandb login` or WANDB_API_KEY), "
                          "or pass --wandb.mode=offline") from None
    if run.offline:
        log.info("W&B run %s, offline: upload it with `wandb sync %s`", run.id, Path(run.dir).parent)
    elif not run.disabled:
        log.info("W&B run %s: %s", run.id, run.url)
    return run
