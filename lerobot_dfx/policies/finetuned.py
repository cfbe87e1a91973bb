"""A finetuned policy: the frozen base steered by the DSRL noise actor or corrected by the ResFiT residual actor
(exploration off), saved and reloaded.

Folder layout (a LeRobot policy folder of type `dfx_finetuned`, see docs/sharing.md):

    config.json                  DfxFinetunedConfig: algo + hyperparameters, dims, base reference, features
    model.safetensors            the agent: actor, critics, target critic(s), temperature
    policy_preprocessor*.json / policy_postprocessor*.json (+ .safetensors)   the base's processors
    base/                        a copy of the frozen base's LeRobot folder (config, weights, processors)
    README.md, learning_curve.png   the model card (from the run's metrics.jsonl)

Only JSON and safetensors are ever read.
"""

from __future__ import annotations

import functools
import json
import logging
import os
from pathlib import Path

import numpy as np
import torch

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
from lerobot_dfx.agents.resfit import ResFiTAgent, ResFiTConfig
from lerobot_dfx.config_types import POLICY_MODES
from lerobot_dfx.errors import CheckpointError
from lerobot_dfx.policies.dfx_finetuned import DfxFinetunedConfig, DfxFinetunedPolicy, make_agent
from lerobot_dfx.policies.dfx_finetuned.configuration_dfx_finetuned import EMBEDDED_BASE
from lerobot_dfx.policies.frozen_base import FrozenBase

log = logging.getLogger(__name__)

POLICY_TYPE = "dfx_finetuned"
CARD_NAME = "README.md"
CURVE_NAME = "learning_curve.png"

__all__ = ["FinetunedPolicy", "agent_dims", "is_finetuned_dir", "load_finetuned", "load_finetuned_policy",
           "make_agent", "push_to_finetuned", "save_finetuned", "write_model_card"]


class FinetunedPolicy:
    """What evaluation runs, exploration off, in one of two modes. DSRL: the base fed a sample of the noise actor
    ('stochastic', what the DSRL reference evaluates) or its mode w = b tanh(mu(s)) ('deterministic'). ResFiT: the
    base's sample plus the residual, with ('stochastic') or without ('deterministic', the reference's) the actor's
    exploration noise."""

    def __init__(self, base: FrozenBase, agent, seed: int = 0, mode: str = "stochastic"):
        if mode not in POLICY_MODES:
            raise ValueError(f"mode must be one of {POLICY_MODES}, got {mode!r}")
        self.base, self.agent, self.mode = base, agent, mode
        self.n_obs_steps = base.n_obs_steps
        self.generator = torch.Generator().manual_seed(seed)  # the actor's (and ResFiT's base) noise at eval

    @torch.no_grad()
    def act(self, observation) -> np.ndarray:
        s = self.base.condition(observation)
        chunk = self.agent.policy_chunk(s, self.base, generator=self.generator, mode=self.mode)
        return self.base.to_env_action(chunk).cpu().numpy()


def agent_dims(base: FrozenBase) -> dict:
    obs_dim = base.condition({k: torch.zeros(1, base.n_obs_steps, *s) for k, s in base.feature_shapes().items()
                              if k != "action"}).shape[-1]
    return {"obs_dim": obs_dim, "noise_shape": list(base.noise_shape), "chunk_dim": base.n_action_steps * base.action_dim}


# ---- saving ------------------------------------------------------------------------------------------------------
def _base_config(base_dir: Path):
    """The base's LeRobot config, read (through a draccus parser) once per version of its config.json: a run saves
    its policy several times (each checkpoint, the final and the best policy), from one base. Callers only read it."""
    config_file = Path(base_dir) / "config.json"
    try:
        stat = config_file.stat()
    except OSError as err:
        raise CheckpointError(f"{config_file} could not be read as a LeRobot policy config: {err}") from err
    return _read_base_config(str(base_dir), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=8)
def _read_base_config(base_dir: str, mtime_ns: int, size: int):
    from lerobot.configs import PreTrainedConfig

    import lerobot_dfx.policies.flow  # noqa: F401  (registers dfx_flow)

    try:
        return PreTrainedConfig.from_pretrained(base_dir)
    except Exception as err:
        raise CheckpointError(f"{Path(base_dir) / 'config.json'} could not be read as a LeRobot policy config: "
                              f"{err}") from err


def finetuned_config(agent, run_config: dict, dims: dict, base_dir: Path) -> DfxFinetunedConfig:
    """The dfx_finetuned config of a run: the base's shapes and features, the agent's hyperparameters."""
    bc = _base_config(base_dir)
    algo = run_config.get("algo", "dsrl")
    base_ref = run_config.get("base", {})
    return DfxFinetunedConfig(
        n_obs_steps=bc.n_obs_steps, n_action_steps=bc.n_action_steps, horizon=bc.horizon,
        input_features=dict(bc.input_features), output_features=dict(bc.output_features),
        normalization_mapping=dict(bc.normalization_mapping),
        base_path=EMBEDDED_BASE, base_source=shareable_base(base_ref.get("path", "")),
        base_source_revision=base_ref.get("revision"), base_type=bc.type,
        num_inference_steps=run_config.get("num_inference_steps"), algo=algo,
        policy_mode=run_config.get("policy_mode_deployed", "stochastic"),
        dsrl=agent.cfg if algo == "dsrl" else DSRLConfig(),
        resfit=agent.cfg if algo == "resfit" else ResFiTConfig(),
        obs_dim=int(dims["obs_dim"]), noise_shape=[int(x) for x in dims["noise_shape"]], chunk_dim=int(dims["chunk_dim"]),
        task=str(run_config.get("task", "")), seed=int(run_config.get("seed", 0)),
        device=run_config.get("device", "cpu"), license="apache-2.0",
        tags=["lerobot-dfx", algo, str(run_config.get("task", ""))],
    )


def shareable_base(path: str) -> str:
    """The base as a shared file names it: its Hub id, or "" for a local folder (the policy bundles it in base/)."""
    from lerobot_dfx.hub.resolve import is_hub_id

    path = str(path or "")
    return path if path and not Path(path).expanduser().exists() and is_hub_id(path) else ""


def save_finetuned(directory: str | Path, agent: DSRLNAAgent | ResFiTAgent, run_config: dict, dims: dict,
                   rows: list[dict] | None = None, card: bool = True) -> Path:
    """Write the finetuned policy into `directory`: config.json, model.safetensors, the base's processors, a copy
    of the base in base/, train_config.json (the run's config, nothing local in it: see `shareable_config`), and
    with `card`, the model card (README.md + learning_curve.png) from `rows` (default: the folder's metrics.jsonl)."""
    from lerobot_dfx.policies.frozen_base import resolve_pretrained

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    base_ref = run_config["base"]
    base_dir = resolve_pretrained(base_ref["path"], base_ref.get("revision"))
    config = finetuned_config(agent, run_config, dims, base_dir)
    policy = DfxFinetunedPolicy(config, agent=agent, base_dir=base_dir)
    policy.save_pretrained(directory)
    if "finetune_config" in run_config:
        (directory / TRAIN_CONFIG_NAME).write_text(json.dumps(shareable_config(run_config["finetune_config"]),
                                                              indent=2))
    if card:  # a checkpoint's pretrained_model/ has none, as LeRobot's: JSON and safetensors only
        write_model_card(directory, config, run_config, rows=rows)
    return directory


def write_card_of(directory: str | Path, run_config: dict, rows: list[dict]) -> Path:
    """Rewrite the card of a saved policy folder (e.g. best/ once its held-out figure is known)."""
    from lerobot.configs import PreTrainedConfig

    directory = Path(directory)
    config = PreTrainedConfig.from_pretrained(directory)
    return write_model_card(directory, config, run_config, rows=rows)


def load_agent_weights(agent, folder: str | Path):
    """A copy of `agent` holding the weights of the finetuned policy saved in `folder`."""
    import copy

    from safetensors.torch import load_file

    state = load_file(str(Path(folder) / "model.safetensors"), device=str(next(agent.parameters()).device))
    twin = copy.deepcopy(agent)
    twin.load_state_dict({k.removeprefix("agent."): v for k, v in state.items()})
    return twin


# ---- what a shared folder holds: nothing local ---------------------------------------------------------------------
TRAIN_CONFIG_NAME = "train_config.json"  # `lerobot-dfx finetune --config_path=train_config.json`, as LeRobot's
# Run-local fields: where this machine wrote things and which tracker run it logged to, not what was learned.
LOCAL_FIELDS = {"output_dir": "", "overwrite": False, "resume": False, "push_to_hub": False}
LOCAL_TRACKER_FIELDS = {"wandb": ("entity", "notes", "run_id"), "rerun": ("path", "address")}


def shareable_config(given: dict) -> dict:
    """The finetune config a shared folder carries: the base by its Hub id or the bundled `base`, no output folder,
    no tracker entity, notes or run id, and no absolute path (a path inside the working directory becomes
    relative to it; any other becomes its last part)."""
    import copy

    from lerobot_dfx.rl.tracking import WandBConfig
    from lerobot_dfx.viz.rerun_stream import RerunConfig

    config = copy.deepcopy(given)
    config.update(LOCAL_FIELDS)
    config["base"] = {**config.get("base", {}), "path": shareable_base(config.get("base", {}).get("path")) or EMBEDDED_BASE}
    defaults = {"wandb": WandBConfig(), "rerun": RerunConfig()}
    for section, keys in LOCAL_TRACKER_FIELDS.items():
        for key in keys:
            if key in config.get(section, {}):
                config[section][key] = getattr(defaults[section], key)
    return _relative_paths(config)


def _relative_paths(node):
    if isinstance(node, dict):
        return {k: _relative_paths(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_relative_paths(v) for v in node]
    if isinstance(node, str) and node.startswith(("/", "~")):
        path, cwd = Path(node).expanduser(), Path.cwd()
        return str(path.relative_to(cwd)) if path.is_relative_to(cwd) else path.name
    return node


def lerobot_eval_env(task: str) -> str | None:
    """The `lerobot-eval` env flags of a task: our env types are named after the tasks (envs/lerobot_env_types.py),
    LeRobot's own envs keep their type; None for tasks with no LeRobot env (a real robot)."""
    from lerobot_dfx.envs import get_task
    from lerobot_dfx.envs.lerobot_env_types import EXPORTED_FAMILIES

    try:
        spec = get_task(task)
    except Exception:  # noqa: BLE001 - a card of an unknown task names no env
        return None
    if spec.family in EXPORTED_FAMILIES:
        return f"--env.type={task}"
    if spec.family == "lerobot":
        return f"--env.type={spec.kwargs['env_type']} --env.obs_type={spec.kwargs['obs_type']}"
    return None


# ---- the model card ----------------------------------------------------------------------------------------------
def _read_metrics(directory: Path) -> list[dict]:
    path = directory / "metrics.jsonl"
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return [r for r in rows if "eval_success_rate" in r]


def _task_metric(task: str) -> str:
    try:
        from lerobot_dfx.envs import get_task

        return get_task(task).metric
    except Exception:
        return "success"


def plot_learning_curve(rows: list[dict], path: Path, metric: str = "success", title: str = "") -> Path | None:
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    x = [r["env_steps"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    if metric == "return":
        ax.plot(x, [r.get("eval_return", float("nan")) for r in rows], marker="o")
        ax.set_ylabel("eval return")
    else:
        ax.plot(x, [r["eval_success_rate"] for r in rows], marker="o")
        if all("eval_success_lo" in r for r in rows):
            ax.fill_between(x, [r["eval_success_lo"] for r in rows], [r["eval_success_hi"] for r in rows], alpha=0.25,
                            label="95% Wilson interval")
            ax.legend(loc="lower right")
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("eval success rate")
    ax.set_xlabel("env steps")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _card_evaluation(rows: list[dict], metric: str, episodes) -> list[str]:
    """The model card's evaluation section: the final figure and every evaluation of the run."""
    first, last = rows[0], rows[-1]
    lines = [f"| online env steps | {last['env_steps']} |", "", "## Evaluation", ""]
    if metric == "return":
        lines.append(f"Final eval return **{last.get('eval_return', float('nan')):.2f}** over {episodes} episodes "
                     f"(initial {first.get('eval_return', float('nan')):.2f}).")
    else:
        lo, hi = last.get("eval_success_lo"), last.get("eval_success_hi")
        ci = f" (95% Wilson interval {lo:.3f}-{hi:.3f})" if lo is not None and hi is not None else ""
        lines.append(f"Final eval success rate **{last['eval_success_rate']:.3f}**{ci} over {episodes} episodes "
                     f"after {last['env_steps']} env steps (before finetuning: {first['eval_success_rate']:.3f}).")
    if evaluated := [m for m in POLICY_MODES if f"eval_{m}_success_rate" in last]:
        lines.append(f"Policy modes evaluated: {', '.join(evaluated)} (stochastic: a sample of the actor; "
                     "deterministic: its mode); the run's first eval mode is the headline figure.")
    modes = [m for m in POLICY_MODES if f"eval_{m}_success_rate" in last] or [None]
    prefixes = [f"eval_{m}_" if m else "eval_" for m in modes]
    names = [f"{m} " if m else "" for m in modes]
    lines += ["", "| env steps | " + " | ".join(f"{n}success rate | {n}95% interval | {n}return" for n in names) + " |",
              "|---:|" + "---:|---:|---:|" * len(modes)]
    for r in rows:
        cells = [f"{r[p + 'success_rate']:.3f} | {r[p + 'success_lo']:.3f}-{r[p + 'success_hi']:.3f} | "
                 f"{r.get(p + 'return', float('nan')):.3f}" if p + "success_lo" in r else
                 f"{r.get(p + 'success_rate', float('nan')):.3f} |  | {r.get(p + 'return', float('nan')):.3f}"
                 for p in prefixes]
        lines.append(f"| {r['env_steps']} | " + " | ".join(cells) + " |")
    return lines


def _card_hyperparameters(config: DfxFinetunedConfig, run_config: dict) -> dict:
    from dataclasses import asdict

    hyper = {config.algo: asdict(config.algo_config)}
    if run_config.get("exploration_resolved"):
        hyper["exploration"] = run_config["exploration_resolved"]
    for key in ("n_envs", "total_env_steps", "learning_starts", "eval_every", "eval_episodes"):
        if key in run_config:
            hyper.setdefault("run", {})[key] = run_config[key]
    return hyper


def _card_data(config: DfxFinetunedConfig, run_config: dict, rows: list[dict], metric: str, base_is_hub: bool):
    """The card's metadata with huggingface_hub's ModelCardData: tags, base model, dataset, and every evaluation
    mode's final figure as model-index eval results."""
    from huggingface_hub import EvalResult, ModelCardData

    results = []
    last = rows[-1] if rows else {}
    for mode in (m for m in POLICY_MODES if f"eval_{m}_success_rate" in last):
        key = f"eval_{mode}_return" if metric == "return" else f"eval_{mode}_success_rate"
        results.append(EvalResult(task_type="robotics", dataset_type=config.task or "env", dataset_name=config.task or "env",
                                  metric_type="return" if metric == "return" else "success_rate",
                                  metric_name=f"{mode} policy {metric} ({run_config.get('eval_episodes', '?')} episodes, "
                                              f"{last['env_steps']} env steps)", metric_value=float(last[key])))
    demos = run_config.get("demos", {}) if run_config.get("algo") == "resfit" else {}
    return ModelCardData(library_name="lerobot", license="apache-2.0", pipeline_tag="robotics",
                         tags=[t for t in ("lerobot", "robotics", "dfx_finetuned", "lerobot-dfx", config.algo, config.task) if t],
                         base_model=config.base_source if base_is_hub else None,
                         datasets=[demos["repo_id"]] if demos.get("repo_id") else None,
                         model_name=f"{config.task or 'policy'}-{config.algo}-finetuned",
                         eval_results=results or None)


def _card_commands(config: DfxFinetunedConfig, run_config: dict) -> list[str]:
    """The commands that reproduce the run (from its saved config) and evaluate the policy."""
    lines = ["## Reproduce and evaluate", "", "In this folder (`train_config.json` is the run's config; a local base is "
             "the bundled `base/`):", "", "```bash", f"lerobot-dfx finetune --config_path={TRAIN_CONFIG_NAME} "
             "--output_dir=<a new run folder>",
             f"lerobot-dfx eval --policy.path=. --task={config.task or '<task>'} --policy_mode={config.policy_mode}"]
    if env := lerobot_eval_env(config.task):
        lines.append(f"lerobot-eval --policy.path=. {env} --eval.n_episodes=50 --eval.batch_size=10")
    return [*lines, "```", ""]


def _card_kept_policy(run_config: dict, metric: str) -> list[str]:
    """Which of the run's policies this folder holds, in which mode, with its own figures."""
    kept = run_config.get("kept_policy")
    if not kept:
        return []
    sel, held = kept.get("selection") or {}, kept.get("heldout")
    which = {"best": "the run's **best** policy (kept when an evaluation's lower 95% bound beat the kept one's "
                     "figure)", "final": "the run's **final** policy",
             "checkpoint": "the policy of a training checkpoint"}[kept["which"]]
    key, name = ("return_mean", "return") if metric == "return" else ("success_rate", "success rate")
    lines = ["## This policy", "", f"This folder holds {which}, from **{sel.get('env_steps', '?')} env steps**, "
             f"acting in mode `{kept['mode']}`.", ""]
    if held:
        ci = f" (95% interval {held['success_lo']:.3f}-{held['success_hi']:.3f})" if metric != "return" else ""
        lines.append(f"Its {name} on {held['episodes']} held-out episodes (not the ones that chose it): "
                     f"**{held[key]:.3f}**{ci}.")
    if sel:
        lines.append(f"On the evaluation episodes that chose it (and its mode) it scored {sel.get(key, sel.get('score')):.3f}"
                     + ("" if held else ", a figure biased upwards by the choice") + ".")
    return [*lines, ""]


def _card_time(rows: list[dict]) -> list[str]:
    """Where the run's wall time went (lerobot_dfx/timing.py), from its last metrics row."""
    from lerobot_dfx.timing import breakdown_table

    table = breakdown_table(rows[-1]) if rows else []
    if not table:
        return []
    return ["## Where the time went", "", f"Wall time {rows[-1].get('wall_s', 0):.0f} s up to the last evaluation "
            "(base: the frozen base's calls; env: env stepping; scoring: the candidates' critic scores; other: "
            "the rest of the phase, e.g. the learner's network steps).", "", "| phase | part | seconds | share |",
            "|---|---|---:|---:|", *table, ""]


def write_model_card(directory: str | Path, config: DfxFinetunedConfig, run_config: dict | None = None,
                     rows: list[dict] | None = None) -> Path:
    """README.md (Hub model card, metadata through huggingface_hub's ModelCard) and learning_curve.png, from the
    run's metrics `rows` (default: the folder's metrics.jsonl)."""
    from huggingface_hub import ModelCard

    from lerobot_dfx.hub.resolve import is_hub_id

    directory = Path(directory)
    run_config = run_config or {}
    rows = _read_metrics(directory) if rows is None else [r for r in rows if "eval_success_rate" in r]
    metric = _task_metric(config.task)
    method = {"dsrl": "DSRL-NA (SAC over the frozen base's initial noise)",
              "resfit": "ResFiT (off-policy residual actor on the frozen base's action chunk)"}[config.algo]
    preset = run_config.get("preset")
    title = f"{config.task}: {config.algo}" + (f" / {preset}" if preset else "")
    curve = plot_learning_curve(rows, directory / CURVE_NAME, metric, title)
    base_is_hub = bool(config.base_source) and not Path(config.base_source).is_absolute() and is_hub_id(
        config.base_source)
    lines = [f"# {config.task or 'policy'}: {config.base_type} policy finetuned with {config.algo.upper()}", ""]
    lines += [
        f"A frozen LeRobot `{config.base_type}` policy with a {method}, trained online by "
        "`lerobot-dfx finetune`. Exploration is off when it acts.", "",
        "| | |", "|---|---|",
        f"| task | `{config.task}` |",
        f"| method | {method}" + (f", exploration preset `{preset}`" if preset else "") + " |",
        f"| base | {f'`{config.base_source}`' if base_is_hub else 'a local policy folder'}"
        + (f" (revision `{config.base_source_revision}`)" if config.base_source_revision else "")
        + "; a copy is in `base/` |",
        f"| inference steps of the base | {config.num_inference_steps} |",
        f"| seed | {config.seed} |",
        f"| acts in mode | `{config.policy_mode}` |",
    ]
    lines += ["", *_card_kept_policy(run_config, metric)]
    if rows:
        lines += _card_evaluation(rows, metric, run_config.get("eval_episodes", "?"))
    if curve is not None:
        lines += ["", "## Learning curve", "", f"![learning curve]({CURVE_NAME})"]
    lines += ["", *_card_time(rows), "## Hyperparameters", "", "```json", json.dumps(_card_hyperparameters(config, run_config), indent=2),
              "```", "", *_card_commands(config, run_config), "## Usage", "",
              "Needs `lerobot-dfx` installed (it provides the `dfx_finetuned` policy type to LeRobot).", "", "```python",
              "from lerobot_dfx.policies.dfx_finetuned import DfxFinetunedPolicy, load_dfx_finetuned_processors",
              "policy = DfxFinetunedPolicy.from_pretrained('<this repo or folder>')",
              "pre, post = load_dfx_finetuned_processors('<the same folder>')",
              "```", ""]
    card_data = _card_data(config, run_config, rows, metric, base_is_hub)
    card = ModelCard(f"---\n{card_data.to_yaml()}\n---\n\n" + "\n".join(lines))
    path = directory / CARD_NAME
    card.save(path)
    return path


# ---- loading -----------------------------------------------------------------------------------------------------
def _policy_type(config_file: Path) -> str | None:
    try:
        return json.loads(config_file.read_text()).get("type")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None


def is_finetuned_dir(path: str | os.PathLike) -> bool:
    """A `lerobot-dfx finetune` folder, or a Hub id of one (cache/online)."""
    p = Path(path).expanduser()
    if p.is_dir():
        return _policy_type(p / "config.json") == POLICY_TYPE
    from lerobot_dfx.hub.resolve import hub_file, is_hub_id

    config_file = hub_file(str(path), "config.json") if is_hub_id(path) else None
    return config_file is not None and _policy_type(config_file) == POLICY_TYPE


def load_finetuned_policy(path: str | os.PathLike, device: str = "cpu", num_inference_steps: int | None = None,
                          revision: str | None = None) -> DfxFinetunedPolicy:
    """The LeRobot policy (dfx_finetuned layout) from a folder or Hub id."""
    from lerobot.configs import PreTrainedConfig

    from lerobot_dfx.policies.dfx_finetuned.modeling_dfx_finetuned import resolve_folder

    folder = resolve_folder(path, revision)
    if not (folder / "model.safetensors").is_file():  # found before the base is loaded
        raise CheckpointError(
            f"{folder} has no model.safetensors (the finetuned agent's weights); expected a complete `lerobot-dfx "
            "finetune` run folder (config.json, model.safetensors, base/, the processors): the run may have stopped "
            "before saving, or the file was removed"
        )
    try:
        config = PreTrainedConfig.from_pretrained(folder)
    except Exception as err:
        raise CheckpointError(f"{folder / 'config.json'} could not be decoded as a dfx_finetuned config: {err}") from err
    config.device = device
    if num_inference_steps is not None:
        config.num_inference_steps = num_inference_steps
    return DfxFinetunedPolicy.from_pretrained(folder, config=config)


def load_finetuned(directory: str | Path, device: str = "cpu", num_inference_steps: int | None = None,
                   seed: int = 0, revision: str | None = None, mode: str | None = None) -> FinetunedPolicy:
    """The finetuned policy of a folder or Hub id, acting in `mode` (default: the mode it was saved with)."""
    policy = load_finetuned_policy(directory, device=device, num_inference_steps=num_inference_steps, revision=revision)
    return FinetunedPolicy(policy.base, policy.agent.eval(), seed=seed, mode=mode or policy.config.policy_mode)


def push_to_finetuned(folder: str | Path, repo_id: str, private: bool = False, **kwargs) -> str:
    """Push a finetuned folder to the Hub (see `lerobot_dfx.hub.push.push_folder`); returns the repo URL."""
    from lerobot_dfx.hub.push import push_folder

    return push_folder(folder, repo_id, private=private, **kwargs)
