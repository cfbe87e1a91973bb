"""`lerobot-dfx export`: a LeRobot policy folder from any training checkpoint of a finetune run.

    lerobot-dfx export --checkpoint=outputs/finetune/two_route_dfexpense_s0/checkpoints/last --output_dir=policy_20k

A run keeps its final policy at the run folder's root, its best one in best/, and the policy of each kept
checkpoint in `checkpoints/<step>/pretrained_model` (LeRobot's layout). This command rebuilds the policy from the
checkpoint's learner state itself, so it also serves checkpoints written before pretrained_model/ existed: the run's
run_config.json says how to rebuild the agent, and the base comes from the run's reference (or its bundled base/).
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

from lerobot_dfx.config_types import POLICY_MODES
from lerobot_dfx.errors import CheckpointError, ConfigError
from lerobot_dfx.validation import non_empty, one_of, output_folder

log = logging.getLogger(__name__)


@dataclass
class ExportConfig:
    # A training checkpoint: <run>/checkpoints/step_<n>, <run>/checkpoints/last, or a run folder (its newest).
    checkpoint: str = ""
    # The policy folder to write (LeRobot's layout: `lerobot-eval --policy.path=` and `lerobot-dfx eval` load it).
    output_dir: str = ""
    # How the exported policy acts: 'best' (the mode that scored higher at the checkpoint's last evaluation, ties to
    # the run's first eval mode), 'stochastic' or 'deterministic'.
    policy_mode: str = "best"
    # Replace an existing output folder (otherwise an existing non-empty folder is an error and is left untouched).
    overwrite: bool = False

    def __post_init__(self):
        non_empty(self, "checkpoint")
        non_empty(self, "output_dir")
        output_folder(self, "output_dir")
        one_of(self, "policy_mode", ("best", *POLICY_MODES))


def run_folder_of(checkpoint: Path) -> Path:
    """The run folder a checkpoint belongs to: the nearest parent holding run_config.json."""
    for parent in checkpoint.parents:
        if (parent / "run_config.json").is_file():
            return parent
    raise CheckpointError(f"no run_config.json above {checkpoint}: export needs the checkpoint inside its finetune "
                          "run folder (<run>/checkpoints/...)")


def _base_dir(run_config: dict, run_dir: Path) -> Path:
    """The run's base: its reference when it still resolves, else the copy the run folder bundles."""
    from lerobot_dfx.policies.frozen_base import resolve_pretrained

    try:
        return resolve_pretrained(run_config["base"]["path"], run_config["base"].get("revision"))
    except Exception as err:  # noqa: BLE001 - a moved local base or an offline hub id: the bundled copy serves
        if (run_dir / "base" / "model.safetensors").is_file():
            return run_dir / "base"
        raise CheckpointError(f"the run's base {run_config['base']['path']!r} cannot be found ({err}) and {run_dir} "
                              "bundles no base/ copy") from err


def _algorithm_config(run_config: dict):
    from lerobot_dfx.agents.dsrl import DSRLConfig
    from lerobot_dfx.agents.resfit import ResFiTConfig

    fields = {k: v for k, v in run_config["algorithm"].items() if k != "type"}
    return {"dsrl": DSRLConfig, "resfit": ResFiTConfig}[run_config["algo"]](**fields)


def export(cfg: ExportConfig) -> dict:
    from dataclasses import asdict

    from lerobot_dfx.agents.config import make_agent
    from lerobot_dfx.envs import get_task
    from lerobot_dfx.policies.finetuned import agent_dims, save_finetuned
    from lerobot_dfx.policies.frozen_base import FrozenBase
    from lerobot_dfx.rl.checkpoint import load_agent_state, read_checkpoint, read_run_config, resolve_checkpoint
    from lerobot_dfx.rl.keeper import candidate_of_row, deployed_mode_of_row

    folder = resolve_checkpoint(Path(cfg.checkpoint).expanduser())
    out = Path(cfg.output_dir).expanduser()
    if out.exists() and any(out.iterdir()) and not cfg.overwrite:
        raise ConfigError(f"--output_dir={out} already exists; pass --overwrite=true to replace it or choose another")
    run_dir = run_folder_of(folder)
    run_config = read_run_config(run_dir)
    step, state = read_checkpoint(folder)
    base_dir = _base_dir(run_config, run_dir)
    base = FrozenBase.from_pretrained(base_dir, num_inference_steps=run_config.get("num_inference_steps"))
    dims = agent_dims(base)
    agent = make_agent(_algorithm_config(run_config), dims)
    load_agent_state(agent, state["agent"])
    rows = [r for r in state.get("metrics_rows", []) if "eval_success_rate" in r]
    metric = get_task(run_config["task"]).metric
    mode = deployed_mode_of_row(rows[-1] if rows else {}, cfg.policy_mode, run_config.get("eval_modes", ["stochastic"]),
                                metric)
    kept = candidate_of_row(rows[-1], mode, metric) if rows else None
    bundled = base_dir == run_dir / "base"  # else the run's own reference, kept so a hub id stays one
    base_ref = {**run_config["base"], "path": str(base_dir) if bundled else run_config["base"]["path"]}
    policy_config = {**run_config, "base": base_ref, "policy_mode_deployed": mode,
                     "kept_policy": {"which": "checkpoint", "mode": mode,
                                     "selection": asdict(kept) if kept else None, "heldout": None}}
    if out.exists():
        shutil.rmtree(out)
    save_finetuned(out, agent.eval(), policy_config, dims, rows=rows)
    log.info("exported the checkpoint at %d env steps (%s) to %s", step, folder, out)
    return {"checkpoint": str(folder), "env_steps": step, "output_dir": str(out), "policy_mode": mode}
