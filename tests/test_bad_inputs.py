"""Bad input: one case per row of docs/bad_inputs.md, in the same order.

The policy: a bad input gets exit status 2 and one line `lerobot-dfx <cmd>: error: <message>` on stderr (a DfxError,
no traceback); the message names what was wrong and what was expected; nothing the user gave (an output folder, a
dataset, a checkpoint) is deleted or changed. Every case runs `lerobot_dfx.cli.main` in-process and fails before any
real training: validation, checkpoint loading and env/base checks all come first.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import untrained_base

from lerobot_dfx.cli import main

# Tiny finetune budgets: should a validation ever let a case through, it still ends in seconds.
TINY = ["--total_env_steps=8", "--eval_every=8", "--eval_episodes=1", "--eval_n_envs=1", "--n_envs=2",
        "--learning_starts=4", "--algorithm.hidden=16", "--algorithm.layers=2", "--algorithm.ensemble_size=2",
        "--algorithm.batch_size=4", "--algorithm.noise_critic_steps=1", "--algorithm.gradient_steps=1",
        '--env_kwargs={"max_episode_steps": 8}']
EVAL = ["--episodes=1", "--n_envs=1", "--output="]


# ---- fixtures and helpers --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def base_dir(tmp_path_factory) -> Path:
    """A tiny untrained diffusion base shaped for two_route (obs (4,) + (4,), action (2,))."""
    return untrained_base("two_route", tmp_path_factory.mktemp("bad_inputs") / "base", stats_steps=24)


@pytest.fixture(scope="module")
def run_dir(base_dir, tmp_path_factory) -> Path:
    """A finished (8 env steps) `lerobot-dfx finetune` run folder."""
    out = tmp_path_factory.mktemp("bad_inputs") / "run"
    assert main(["finetune", f"--base.path={base_dir}", f"--output_dir={out}", *TINY]) == 0
    return out


def finetune_args(base_dir, out, *extra) -> list[str]:
    tiny = TINY if "--algorithm.type=resfit" not in extra else [a for a in TINY if "noise_critic_steps" not in a]
    return ["finetune", f"--base.path={base_dir}", f"--output_dir={out}", *tiny, *extra]


def expect_error(rc: int, err: str, command: str, *patterns: str) -> str:
    """Exit 2, the last stderr line is the one-line `lerobot-dfx <command>: error: ...` and matches every pattern."""
    assert rc == 2, f"exit status {rc}, stderr:\n{err}"
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    prefix = f"lerobot-dfx {command}: error: "
    assert lines and lines[-1].startswith(prefix), f"the last stderr line is not the one-line error:\n{err}"
    message = lines[-1][len(prefix):]
    for pattern in patterns:
        assert re.search(pattern, message), f"{pattern!r} not in the message: {message}"
    return message


def run(capsys, args: list[str]) -> tuple[int, str]:
    rc = main([str(a) for a in args])
    return rc, capsys.readouterr().err


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under folder with the hash of its bytes: equal snapshots = nothing deleted or changed."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def user_folder(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "notes.txt").write_text("the user's own file")
    return path


def make_dataset(root: Path, features: dict, frames: int = 12) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create("local/bad", fps=20, features=features, root=root, use_videos=False)
    for _ in range(frames):
        ds.add_frame({**{k: np.zeros(f["shape"], np.bool_ if f["dtype"] == "bool" else np.float32)
                         for k, f in features.items()}, "task": "t"})
    ds.save_episode()
    ds.finalize()
    return root


def vec(n: int, dtype: str = "float32") -> dict:
    return {"dtype": dtype, "shape": (n,), "names": None}


# ---- 1. config values --------------------------------------------------------------------------------------------
FINETUNE_CONFIG_CASES = [
    ("unknown_preset", ["--preset=greedy"], ["^--preset='greedy': must be one of 'dfexpense', 'vanilla', .*'plan2explore'$"]),
    ("n_envs_zero", ["--n_envs=0"], [r"^--n_envs=0: must be an integer >= 1$"]),
    ("p_greater_than_m", ["--exploration.m=3", "--exploration.p=4"],
     [r"^--exploration\.p=4: must be an integer in \[0, m=3\] \(the BC-SR candidates are among the M\)$"]),
    ("alpha_on_a_k1_ensemble", ["--exploration.alpha=0.5", "--algorithm.ensemble_size=1"],
     [r"^--algorithm\.ensemble_size=1: must be >= 2: exploration 'dfexpense' scores candidates with the ensemble$"]),
    ("unknown_algo", ["--algorithm.type=ppo"], ["^--algorithm.type: invalid choice: 'ppo'", "'dsrl', 'resfit'"]),
    ("unknown_exploration_type", ["--exploration.type=greedy"],
     ["^--exploration.type: invalid choice: 'greedy'", "'dfexpense', 'vanilla', 'maxq'"]),
    ("bad_exploration_value", ["--exploration.value=max"], [r"^--exploration\.value='max': must be one of 'min', 'mean'$"]),
    ("negative_gradient_steps", ["--algorithm.gradient_steps=-1"], [r"^--algorithm\.gradient_steps=-1: must be an integer >= 0$"]),
    ("preset_and_other_exploration", ["--preset=maxq", "--exploration.alpha=0.3"],
     ["--preset=maxq and --exploration .* name different methods: pass --exploration.type=maxq"]),
    ("bad_eval_modes", ["--eval_modes=[greedy]"], ["^--eval_modes=\\['greedy'\\]: must be a non-empty list of distinct"]),
    ("negative_learner_threads", ["--learner_threads=-1"], [r"^--learner_threads=-1: must be an integer >= 0$"]),
    ("push_to_hub_without_repo_id", ["--push_to_hub=true"], ["--push_to_hub=true needs --repo_id=<user or org>/<name>"]),
    ("bad_rerun_mode", ["--rerun.mode=bogus"], ["rerun.mode must be one of off, spawn, connect, save", "'bogus'"]),
    ("policy_mode_never_evaluated", ["--eval_modes=[deterministic]", "--policy_mode=stochastic"],
     [r"^--policy_mode='stochastic': must be 'best' or one of eval_modes \['deterministic'\]: a kept policy is "
      "chosen by its evaluations$"]),
    ("negative_final_eval_episodes", ["--final_eval_episodes=-1"],
     [r"^--final_eval_episodes=-1: must be an integer >= 0 or null$"]),
    ("bad_push_policy", ["--push_policy=last"], [r"^--push_policy='last': must be one of 'best', 'final'$"]),
    ("zero_rerun_timeout", ["--rerun.timeout_s=0"], [r"^--rerun\.timeout_s=0\.0: must be a finite number > 0$"]),
    ("negative_wandb_finish_timeout", ["--wandb.finish_timeout_s=-1"],
     [r"^--wandb\.finish_timeout_s=-1\.0: must be a finite number > 0$"]),
    ("rerun_address_not_a_url", ["--rerun.mode=connect", "--rerun.address=localhost:9876"],
     [r"^--rerun\.address='localhost:9876': must be a Rerun gRPC URL such as rerun\+http://127\.0\.0\.1:9876/proxy$"]),
]


@pytest.mark.parametrize("extra,patterns", [c[1:] for c in FINETUNE_CONFIG_CASES],
                         ids=[c[0] for c in FINETUNE_CONFIG_CASES])
def test_finetune_config_value(extra, patterns, base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    expect_error(*run(capsys, finetune_args(base_dir, out, *extra)), "finetune", *patterns)
    assert not out.exists()  # rejected before anything was written


OTHER_CONFIG_CASES = [
    ("eval_zero_episodes", ["eval", "--episodes=0", "--output="], "eval", [r"^--episodes=0: must be an integer >= 1$"]),
    ("eval_zero_inference_steps", ["eval", "--policy.path={base}", "--num_inference_steps=0", *EVAL], "eval",
     [r"^--num_inference_steps=0: must be an integer >= 1 or null$"]),
    ("eval_unknown_device", ["eval", "--policy.path={base}", "--device=gpu", *EVAL], "eval",
     ["device 'gpu' is not a torch device", "expected cpu, cuda"]),
    pytest.param("eval_cuda_without_gpu", ["eval", "--policy.path={base}", "--device=cuda", *EVAL], "eval",
                 ["device 'cuda'", "CUDA is not available", "--device=cpu"],
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")),
    ("eval_output_is_a_folder", ["eval", "--policy.path={base}", "--output={tmp}", "--episodes=1", "--n_envs=1"],
     "eval", ["^--output='.*': must be the path of the JSON report file to write, not an existing folder",
              r"\(e\.g\. --output=.*/eval\.json\)$"]),
    ("pretrain_zero_groups", ["pretrain", "--model.n_groups=0", "--dataset.root={tmp}/none", "--output_dir={tmp}/o"],
     "pretrain", [r"^--model\.n_groups=0: must be an integer >= 1$"]),
    ("pretrain_negative_lr", ["pretrain", "--lr=-1", "--dataset.root={tmp}/none", "--output_dir={tmp}/o"],
     "pretrain", [r"^--lr=-1\.0: must be a finite number > 0$"]),
]


def _id(case):
    return case.values[0] if hasattr(case, "values") else case[0]


@pytest.mark.parametrize("name,args,command,patterns", OTHER_CONFIG_CASES, ids=[_id(c) for c in OTHER_CONFIG_CASES])
def test_eval_and_pretrain_config_value(name, args, command, patterns, base_dir, tmp_path, capsys):
    args = [a.format(base=base_dir, tmp=tmp_path) for a in args]
    before = snapshot(tmp_path)
    expect_error(*run(capsys, args), command, *patterns)
    assert snapshot(tmp_path) == before and not (tmp_path / "o").exists()


# ---- 2. CLI arguments --------------------------------------------------------------------------------------------
def test_unknown_command(capsys):
    rc, err = run(capsys, ["finetun", "--preset=vanilla"])
    assert rc == 2 and "Traceback" not in err
    assert err.startswith("lerobot-dfx: unknown command 'finetun'")
    assert "commands:" in err and "  finetune " in err  # the usage lists the real ones


@pytest.mark.parametrize("arg, message", [
    ("--nonsense=1", "unrecognized arguments: --nonsense=1"),
    ("--algorithm.hiden=16", "unrecognized arguments: --algorithm.hiden=16"),
], ids=["top_level", "nested_typo"])
def test_unknown_field(arg, message, base_dir, tmp_path, capsys):
    # argparse's and draccus's own errors come out as one line too (no usage dump), exit 2.
    assert main(finetune_args(base_dir, tmp_path / "run", arg)) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"lerobot-dfx finetune: error: {message}"]
    assert not (tmp_path / "run").exists()



def test_malformed_env_kwargs_json(base_dir, tmp_path, capsys):
    expect_error(*run(capsys, finetune_args(base_dir, tmp_path / "run", "--env_kwargs={bad json")), "finetune",
                 "--env_kwargs", "JSON|YAML", r"\{bad json")


def test_non_integer_value(base_dir, tmp_path, capsys):
    expect_error(*run(capsys, finetune_args(base_dir, tmp_path / "run", "--n_envs=abc")), "finetune",
                 "n_envs", "'abc'", "int")


def test_missing_config_file(tmp_path, capsys):
    expect_error(*run(capsys, ["eval", f"--config_path={tmp_path / 'missing.yaml'}"]), "eval",
                 "missing.yaml", "does not exist|[Nn]o such file")


# ---- 3. checkpoints ----------------------------------------------------------------------------------------------
def test_base_path_does_not_exist(tmp_path, capsys):
    expect_error(*run(capsys, finetune_args(tmp_path / "no_base", tmp_path / "run")), "finetune",
                 "checkpoint directory '.*no_base' does not exist", "expected a folder written by `lerobot-dfx pretrain`",
                 "or a hub id like 'user/name'")


def test_folder_without_config_json(tmp_path, capsys):
    folder = user_folder(tmp_path / "my_folder")
    expect_error(*run(capsys, ["eval", f"--policy.path={folder}", *EVAL]), "eval",
                 "my_folder has no config.json", "not a LeRobot policy folder", "expected one written by")
    assert (folder / "notes.txt").read_text() == "the user's own file"


def test_config_of_a_non_diffusion_policy(base_dir, tmp_path, capsys):
    bad = tmp_path / "act_policy"
    shutil.copytree(base_dir, bad)
    config = json.loads((bad / "config.json").read_text())
    (bad / "config.json").write_text(json.dumps({**config, "type": "act"}))
    before = snapshot(bad)
    expect_error(*run(capsys, ["eval", f"--policy.path={bad}", *EVAL]), "eval",
                 "unsupported policy type 'act'", "bases of type diffusion, dfx_flow")
    assert snapshot(bad) == before


def test_truncated_weights(base_dir, tmp_path, capsys):
    bad = tmp_path / "truncated"
    shutil.copytree(base_dir, bad)
    weights = bad / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    before = snapshot(bad)
    expect_error(*run(capsys, ["eval", f"--policy.path={bad}", *EVAL]), "eval",
                 "truncated/model.safetensors could not be loaded", "corrupted or belongs to another architecture")
    assert snapshot(bad) == before


def test_finetune_run_folder_given_as_base(run_dir, tmp_path, capsys):
    expect_error(*run(capsys, finetune_args(run_dir, tmp_path / "run2")), "finetune",
                 "`lerobot-dfx finetune` run", "'dfx_finetuned'", "not a base", "its base/ subfolder")


def test_eval_of_a_run_folder_without_weights(run_dir, tmp_path, capsys):
    broken = tmp_path / "run"
    shutil.copytree(run_dir, broken)
    (broken / "model.safetensors").unlink()
    expect_error(*run(capsys, ["eval", f"--policy.path={broken}", *EVAL]), "eval",
                 "run has no model.safetensors", "finetuned agent's weights", "expected a complete `lerobot-dfx finetune` run")


def test_hub_id_not_in_the_offline_cache(tmp_path, monkeypatch, capsys):
    import huggingface_hub.constants as hf_constants

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(hf_constants, "HF_HUB_CACHE", str(tmp_path / "empty_cache"))
    expect_error(*run(capsys, ["eval", "--policy.path=someone/not-cached-policy", *EVAL]), "eval",
                 "'someone/not-cached-policy'", "not in the local cache", "--policy.path=", "hf download",
                 "HF_HUB_OFFLINE=1")


# ---- 4. datasets -------------------------------------------------------------------------------------------------
def test_pretrain_dataset_root_missing(tmp_path, capsys):
    expect_error(*run(capsys, ["pretrain", f"--dataset.root={tmp_path / 'no_demos'}", f"--output_dir={tmp_path / 'o'}"]),
                 "pretrain", "dataset folder .*no_demos does not exist", "record one with `lerobot-dfx demos`")
    assert not (tmp_path / "o").exists()


def test_pretrain_folder_that_is_not_a_dataset(tmp_path, capsys):
    folder = user_folder(tmp_path / "csv_data")
    expect_error(*run(capsys, ["pretrain", f"--dataset.root={folder}", f"--output_dir={tmp_path / 'o'}"]),
                 "pretrain", "csv_data is not a LeRobotDataset", "meta/info.json is missing")
    assert snapshot(folder) == {"notes.txt": hashlib.sha256(b"the user's own file").hexdigest()}


def test_pretrain_dataset_without_action(tmp_path, capsys):
    root = make_dataset(tmp_path / "no_action", {"observation.state": vec(4), "observation.environment_state": vec(4)})
    before = snapshot(root)
    expect_error(*run(capsys, ["pretrain", f"--dataset.root={root}", "--dataset.repo_id=local/bad",
                               f"--output_dir={tmp_path / 'o'}", "--steps=1"]), "pretrain",
                 "no_action lacks the features a diffusion policy needs: action", "it has: .*observation.state")
    assert snapshot(root) == before and not (tmp_path / "o").exists()


@pytest.fixture()
def three_dim_action_demos(tmp_path) -> Path:
    """Demos of another task: action (3,) where the two_route base acts in (2,)."""
    return make_dataset(tmp_path / "act3_demos", {"observation.state": vec(4), "observation.environment_state": vec(4),
                                                  "action": vec(3), "next.reward": vec(1),
                                                  "next.success": vec(1, "bool")})


def test_resfit_demos_with_another_action_shape(base_dir, three_dim_action_demos, tmp_path, capsys):
    args = finetune_args(base_dir, tmp_path / "run", "--algorithm.type=resfit", f"--demos.root={three_dim_action_demos}",
                         "--demos.repo_id=local/bad", "--algorithm.hidden=16", "--algorithm.layers=2",
                         "--algorithm.ensemble_size=2", "--algorithm.batch_size=4")
    expect_error(*run(capsys, args), "finetune", "demo dataset", "act3_demos", r"action: the base expects \(2,\)",
                 r"the dataset has \(3,\)")


def test_demo_dataset_check_names_the_dataset(base_dir, three_dim_action_demos):
    # The check the finetune.py fix above calls, on its own.
    from lerobot_dfx.datasets.lerobot_dataset import check_dataset_fits_base, load_dataset
    from lerobot_dfx.errors import FeatureMismatchError
    from lerobot_dfx.policies.frozen_base import FrozenBase

    with pytest.raises(FeatureMismatchError, match=r"demo dataset .*act3_demos does not fit the base: action: the base "
                                                   r"expects \(2,\), the dataset has \(3,\)"):
        check_dataset_fits_base(load_dataset("local/bad", str(three_dim_action_demos)), FrozenBase.from_pretrained(base_dir))


def test_import_robomimic_file_that_is_not_hdf5(tmp_path, capsys):
    fake = tmp_path / "low_dim.hdf5"
    fake.write_text("not an hdf5 file")
    expect_error(*run(capsys, ["import-robomimic", f"--hdf5_path={fake}", f"--output_dir={tmp_path / 'o'}"]),
                 "import-robomimic", "low_dim.hdf5", "hdf5|HDF5")
    assert fake.read_text() == "not an hdf5 file" and not (tmp_path / "o").exists()


# ---- 5. env mismatches -------------------------------------------------------------------------------------------
MISMATCH = [r"the base policy does not fit this env: observation.state: the checkpoint expects \(4,\), the env gives",
            r"action: the checkpoint expects \(2,\), the env takes", "use a base pretrained on this task"]


@pytest.mark.parametrize("command,task", [("eval", "hopper"), ("finetune", "hopper"),
                                          pytest.param("eval", "robomimic_lift", marks=pytest.mark.slow)],
                         ids=["eval-hopper", "finetune-hopper", "eval-robomimic_lift"])
def test_two_route_base_on_another_task(command, task, base_dir, tmp_path, capsys):
    if command == "eval":
        args = ["eval", f"--policy.path={base_dir}", f"--task={task}", *EVAL]
    else:
        args = ["finetune", f"--base.path={base_dir}", f"--task={task}", f"--output_dir={tmp_path / 'run'}",
                *[a for a in TINY if not a.startswith("--env_kwargs")]]
    expect_error(*run(capsys, args), command, *MISMATCH)
    assert not (tmp_path / "run" / "model.safetensors").exists()


def test_unknown_task(base_dir, capsys):
    expect_error(*run(capsys, ["eval", f"--policy.path={base_dir}", "--task=two_routes", *EVAL]), "eval",
                 "unknown task 'two_routes'", "available tasks: .*two_route")


def test_unknown_env_kwarg(base_dir, capsys):
    expect_error(*run(capsys, ["eval", f"--policy.path={base_dir}", '--env_kwargs={"max_steps": 8}', *EVAL]), "eval",
                 r"task 'two_route' does not take env kwargs \['max_steps'\]", "it takes max_episode_steps, ")


def test_bad_env_kwarg_value(base_dir, capsys):
    expect_error(*run(capsys, ["eval", f"--policy.path={base_dir}", '--env_kwargs={"cameras": ["side"]}', *EVAL]),
                 "eval", "task 'two_route' rejected --env_kwargs", "one camera, 'top'", r"got cameras=\['side'\]")


# ---- 6. existing outputs -----------------------------------------------------------------------------------------
def test_finetune_into_an_existing_run_folder(run_dir, base_dir, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    before = snapshot(out)
    expect_error(*run(capsys, finetune_args(base_dir, out)), "finetune",
                 "run already exists", "pass --overwrite=true to replace it")
    assert snapshot(out) == before


def test_pretrain_into_an_existing_folder(tmp_path, capsys):
    out = user_folder(tmp_path / "my_base")
    expect_error(*run(capsys, ["pretrain", f"--dataset.root={tmp_path / 'none'}", f"--output_dir={out}"]), "pretrain",
                 "my_base already exists", "--overwrite=true")
    assert snapshot(out) == {"notes.txt": hashlib.sha256(b"the user's own file").hexdigest()}


def test_overwrite_with_a_bad_base_keeps_the_old_run(run_dir, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    before = snapshot(out)
    expect_error(*run(capsys, finetune_args(tmp_path / "no_base", out, "--overwrite=true")), "finetune",
                 "no_base' does not exist")
    assert snapshot(out) == before


# ---- 7. every config field (issue 14): checked in its config's __post_init__, before anything runs ---------------
# (id, command, arguments, patterns). {base}: the tiny base; {out}: an output path that must stay absent; {file}: an
# existing file of the user's; {folder}: an existing folder of the user's. The message is
# `--<field path>=<value>: must be <what is allowed>` (a few older messages keep their wording, see the docs).
FI = "finetune"
FIELD_CASES = [
    # ResFiTConfig (--algorithm.type=resfit --algorithm.*)
    ("resfit_zero_hidden", FI, ["--algorithm.type=resfit", "--algorithm.hidden=0"], [r"^--algorithm\.hidden=0: must be an integer >= 1$"]),
    ("resfit_negative_layers", FI, ["--algorithm.type=resfit", "--algorithm.layers=-1"], [r"^--algorithm\.layers=-1: must be an integer >= 0$"]),
    ("resfit_unknown_activation", FI, ["--algorithm.type=resfit", "--algorithm.activation=gelu"],
     [r"^--algorithm\.activation='gelu': must be one of 'tanh', 'relu', 'mish'$"]),
    ("resfit_zero_ensemble", FI, ["--algorithm.type=resfit", "--algorithm.ensemble_size=0"], [r"^--algorithm\.ensemble_size=0: must be an integer >= 1$"]),
    ("resfit_zero_action_scale", FI, ["--algorithm.type=resfit", "--algorithm.action_scale=0"],
     [r"^--algorithm\.action_scale=0\.0: must be a finite number > 0$"]),
    ("resfit_negative_exploration_std", FI, ["--algorithm.type=resfit", "--algorithm.exploration_std=-0.1"],
     [r"^--algorithm\.exploration_std=-0\.1: must be a finite number >= 0$"]),
    ("resfit_nan_target_noise", FI, ["--algorithm.type=resfit", "--algorithm.target_noise_std=nan"],
     [r"^--algorithm\.target_noise_std=nan: must be a finite number >= 0$"]),
    ("resfit_negative_noise_clip", FI, ["--algorithm.type=resfit", "--algorithm.target_noise_clip=-1"],
     [r"^--algorithm\.target_noise_clip=-1\.0: must be a finite number >= 0$"]),
    ("resfit_zero_n_step", FI, ["--algorithm.type=resfit", "--algorithm.n_step=0"], [r"^--algorithm\.n_step=0: must be an integer >= 1$"]),
    ("resfit_gamma_above_one", FI, ["--algorithm.type=resfit", "--algorithm.gamma=1.5"], [r"^--algorithm\.gamma=1\.5: must be a number in \(0, 1\]$"]),
    ("resfit_zero_gamma", FI, ["--algorithm.type=resfit", "--algorithm.gamma=0"], [r"^--algorithm\.gamma=0\.0: must be a number in \(0, 1\]$"]),
    ("resfit_zero_critic_lr", FI, ["--algorithm.type=resfit", "--algorithm.critic_lr=0"], [r"^--algorithm\.critic_lr=0\.0: must be a finite number > 0$"]),
    ("resfit_nan_actor_lr", FI, ["--algorithm.type=resfit", "--algorithm.actor_lr=nan"], [r"^--algorithm\.actor_lr=nan: must be a finite number > 0$"]),
    ("resfit_negative_weight_decay", FI, ["--algorithm.type=resfit", "--algorithm.weight_decay=-1e-4"],
     [r"^--algorithm\.weight_decay=-0\.0001: must be a finite number >= 0$"]),
    ("resfit_infinite_grad_clip", FI, ["--algorithm.type=resfit", "--algorithm.grad_clip=inf"],
     [r"^--algorithm\.grad_clip=inf: must be a finite number > 0$"]),
    ("resfit_negative_tau", FI, ["--algorithm.type=resfit", "--algorithm.tau=-0.1"], [r"^--algorithm\.tau=-0\.1: must be a number in \(0, 1\]$"]),
    ("resfit_zero_batch", FI, ["--algorithm.type=resfit", "--algorithm.batch_size=0"], [r"^--algorithm\.batch_size=0: must be an integer >= 1$"]),
    ("resfit_negative_gradient_steps", FI, ["--algorithm.type=resfit", "--algorithm.gradient_steps=-1"],
     [r"^--algorithm\.gradient_steps=-1: must be an integer >= 0$"]),
    ("resfit_negative_warmup", FI, ["--algorithm.type=resfit", "--algorithm.critic_warmup_steps=-1"],
     [r"^--algorithm\.critic_warmup_steps=-1: must be an integer >= 0$"]),
    ("resfit_zero_actor_delay", FI, ["--algorithm.type=resfit", "--algorithm.actor_delay=0"], [r"^--algorithm\.actor_delay=0: must be an integer >= 1$"]),
    ("resfit_offline_fraction_one", FI, ["--algorithm.type=resfit", "--algorithm.offline_fraction=1"],
     [r"^--algorithm\.offline_fraction=1\.0: must be a number in \[0, 1\)$"]),
    # ExplorerConfig (--explorer.*; checked whatever the preset is)
    ("explorer_bad_encoder", FI, ["--explorer.encoder=resnet18"],
     [r"^--explorer\.encoder='resnet18': must be 'state', 'torchvision:<arch>' or 'package\.module:factory'$"]),
    ("explorer_zero_image_size", FI, ["--explorer.image_size=0"],
     [r"^--explorer\.image_size=0: must be an integer >= 1$"]),
    ("explorer_zero_embed_dim", FI, ["--explorer.embed_dim=0"], [r"^--explorer\.embed_dim=0: must be an integer >= 1$"]),
    ("explorer_zero_hidden", FI, ["--explorer.hidden=0"], [r"^--explorer\.hidden=0: must be an integer >= 1$"]),
    ("explorer_zero_layers", FI, ["--explorer.layers=0"], [r"^--explorer\.layers=0: must be an integer >= 1$"]),
    ("explorer_zero_ridge", FI, ["--explorer.ridge=0"], [r"^--explorer\.ridge=0\.0: must be a finite number > 0$"]),
    ("explorer_one_model", FI, ["--explorer.ensemble_size=1"],
     [r"^--explorer\.ensemble_size must be >= 2 \(disagreement needs two models\), got 1$"]),
    ("explorer_nan_lr", FI, ["--explorer.lr=nan"], [r"^--explorer\.lr=nan: must be a finite number > 0$"]),
    ("explorer_zero_batch", FI, ["--explorer.batch_size=0"], [r"^--explorer\.batch_size=0: must be an integer >= 1$"]),
    ("explorer_zero_memory", FI, ["--explorer.memory_capacity=0"],
     [r"^--explorer\.memory_capacity=0: must be an integer >= 1$"]),
    # RerunConfig (--rerun.*, finetune and eval)
    ("rerun_zero_every", FI, ["--rerun.every=0"], [r"^--rerun\.every must be >= 1, got 0$"]),
    ("rerun_negative_max_agents", FI, ["--rerun.max_agents=-1"],
     [r"^--rerun\.max_agents=-1: must be an integer >= 0$"]),
    ("rerun_nan_flush", FI, ["--rerun.flush_s=nan"], [r"^--rerun\.flush_s=nan: must be a finite number >= 0$"]),
    ("rerun_connect_without_address", FI, ["--rerun.mode=connect", "--rerun.address="],
     [r"^--rerun\.address='': must be a non-empty string$"]),
    ("rerun_path_is_a_folder", FI, ["--rerun.mode=save", "--rerun.path={folder}"],
     [r"^--rerun\.path='.*a_folder': must be a file to write, not an existing folder$"]),
    # PolicyRef and DatasetConfig inside finetune
    ("finetune_empty_base_path", FI, ["--base.path="], [r"^--base\.path='': must be a non-empty string$"]),
    ("finetune_demos_root_is_a_file", FI, ["--demos.root={file}"],
     [r"^--demos\.root='.*a_file\.txt': must be a LeRobotDataset folder \(or null: load repo_id from the Hub\), "
      r"not a file$"]),
    ("finetune_empty_demos_repo_id", FI, ["--demos.repo_id="], [r"^--demos\.repo_id='': must be a non-empty string$"]),
    # EvalConfig
    ("eval_zero_n_envs", "eval", ["--n_envs=0"], [r"^--n_envs=0: must be an integer >= 1$"]),
    ("eval_negative_seed", "eval", ["--seed=-1"], [r"^--seed=-1: must be an integer >= 0$"]),
    ("eval_empty_policy_path", "eval", ["--policy.path="], [r"^--policy\.path='': must be a non-empty string$"]),
    ("eval_negative_rerun_flush", "eval", ["--rerun.flush_s=-1"],
     [r"^--rerun\.flush_s=-1\.0: must be a finite number >= 0$"]),
    # PretrainConfig, ModelConfig, DatasetConfig
    ("pretrain_zero_steps", "pretrain", ["--steps=0"], [r"^--steps=0: must be an integer >= 1$"]),
    ("pretrain_zero_batch", "pretrain", ["--batch_size=0"], [r"^--batch_size=0: must be an integer >= 1$"]),
    ("pretrain_nan_lr", "pretrain", ["--lr=nan"], [r"^--lr=nan: must be a finite number > 0$"]),
    ("pretrain_zero_lr", "pretrain", ["--lr=0"], [r"^--lr=0\.0: must be a finite number > 0$"]),
    ("pretrain_negative_warmup", "pretrain", ["--warmup_steps=-1"], [r"^--warmup_steps=-1: must be an integer >= 0$"]),
    ("pretrain_negative_weight_decay", "pretrain", ["--weight_decay=-1"],
     [r"^--weight_decay=-1\.0: must be a finite number >= 0$"]),
    ("pretrain_negative_seed", "pretrain", ["--seed=-3"], [r"^--seed=-3: must be an integer >= 0$"]),
    ("pretrain_zero_log_every", "pretrain", ["--log_every=0"], [r"^--log_every=0: must be an integer >= 1$"]),
    ("pretrain_zero_builtin_demos", "pretrain", ["--builtin_demos=0"], [r"^--builtin_demos=0: must be an integer >= 1$"]),
    ("pretrain_output_dir_is_a_file", "pretrain", ["--output_dir={file}"],
     [r"^--output_dir='.*a_file\.txt': must be a folder to write into, not an existing file$"]),
    ("pretrain_empty_output_dir", "pretrain", ["--output_dir="], [r"^--output_dir='': must be a non-empty string$"]),
    ("pretrain_unknown_device", "pretrain", ["--device=gpu"], ["device 'gpu' is not a torch device"]),
    ("pretrain_even_kernel", "pretrain", ["--model.kernel_size=4"],
     [r"^--model\.kernel_size=4: must be an odd integer >= 1$"]),
    ("pretrain_odd_step_embedding", "pretrain", ["--model.diffusion_step_embed_dim=31"],
     [r"^--model\.diffusion_step_embed_dim=31: must be an even integer >= 4$"]),
    ("pretrain_tiny_step_embedding", "pretrain", ["--model.diffusion_step_embed_dim=2"],
     [r"^--model\.diffusion_step_embed_dim=2: must be an even integer >= 4$"]),
    ("pretrain_more_ddim_steps_than_timesteps", "pretrain", ["--model.num_inference_steps=30"],
     [r"^--model\.num_inference_steps=30: must be <= num_train_timesteps = 20 \(DDIM\)$"]),
    ("pretrain_zero_train_timesteps", "pretrain", ["--model.num_train_timesteps=0"],
     [r"^--model\.num_train_timesteps=0: must be an integer >= 1$"]),
    ("pretrain_zero_obs_steps", "pretrain", ["--model.n_obs_steps=0"], [r"^--model\.n_obs_steps=0: must be an integer >= 1$"]),
    ("pretrain_chunk_longer_than_horizon", "pretrain", ["--model.n_action_steps=8"],
     [r"^--model\.n_action_steps=8: must be an integer in \[1, horizon - n_obs_steps \+ 1 = 7\]$"]),
    ("pretrain_empty_down_dims", "pretrain", ["--model.down_dims=[]"],
     [r"^--model\.down_dims=\(\): must be a non-empty list of integers >= 1, e\.g\. \[32, 64\]$"]),
    ("pretrain_groups_not_dividing_widths", "pretrain", ["--model.n_groups=3"],
     [r"^--model\.n_groups=3: must be a divisor of every down_dims entry \[32, 64\]$"]),
    ("pretrain_horizon_not_a_multiple", "pretrain", ["--model.horizon=6"],
     [r"^--model\.horizon=6: must be a multiple of 2\*\*len\(down_dims\) = 4$"]),
    ("pretrain_dataset_root_is_a_file", "pretrain", ["--dataset.root={file}"],
     [r"^--dataset\.root='.*a_file\.txt': must be a LeRobotDataset folder"]),
    # DemosConfig
    ("demos_zero_episodes", "demos", ["--num_episodes=0"], [r"^--num_episodes=0: must be an integer >= 1$"]),
    ("demos_negative_seed", "demos", ["--seed=-1"], [r"^--seed=-1: must be an integer >= 0$"]),
    ("demos_output_dir_is_a_file", "demos", ["--output_dir={file}"],
     [r"^--output_dir='.*a_file\.txt': must be a folder to write into, not an existing file$"]),
    ("demos_empty_repo_id", "demos", ["--repo_id="], [r"^--repo_id='': must be a non-empty string$"]),
    ("demos_task_without_expert", "demos", ["--task=hopper"], ["task 'hopper' has no scripted expert"]),
    # SweepConfig
    ("sweep_missing_experiment", "sweep", ["--experiment={out}.yaml"],
     [r"^--experiment='.*\.yaml': must be an existing experiment YAML file \(configs/experiments/\*\.yaml\) "
      r"\(this path is missing\)$"]),
    ("sweep_experiment_is_a_folder", "sweep", ["--experiment={folder}"], [r"this path is a folder\)$"]),
    ("sweep_negative_jobs", "sweep", ["--jobs=-1"], [r"^--jobs=-1: must be an integer >= 0$"]),
    ("sweep_output_dir_is_a_file", "sweep", ["--output_dir={file}"],
     [r"^--output_dir='.*a_file\.txt': must be a folder to write into, not an existing file$"]),
    # ReportConfig
    ("report_zero_threshold", "report", ["--threshold=0"], [r"^--threshold=0\.0: must be a number in \(0, 1\]$"]),
    ("report_threshold_above_one", "report", ["--threshold=1.5"], [r"^--threshold=1\.5: must be a number in \(0, 1\]$"]),
    ("report_nan_threshold", "report", ["--threshold=nan"], [r"^--threshold=nan: must be a number in \(0, 1\]$"]),
    ("report_negative_max_env_steps", "report", ["--max_env_steps=-1"],
     [r"^--max_env_steps=-1: must be an integer >= 0$"]),
    ("report_out_is_a_file", "report", ["--out={file}"],
     [r"^--out='.*a_file\.txt': must be a folder to write into, not an existing file$"]),
    ("report_runs_is_a_file", "report", ["--runs={file}"],
     [r"^--runs='.*a_file\.txt': must be a folder holding run folders, not a file$"]),
    # RobomimicImportConfig
    ("import_hdf5_path_is_a_folder", "import-robomimic", ["--hdf5_path={folder}"],
     [r"^--hdf5_path='.*a_folder': must be a robomimic low_dim\.hdf5 file, not a folder$"]),
    ("import_output_dir_is_a_file", "import-robomimic", ["--output_dir={file}"],
     [r"^--output_dir='.*a_file\.txt': must be a folder to write into, not an existing file$"]),
    ("import_empty_repo_id", "import-robomimic", ["--repo_id="], [r"^--repo_id='': must be a non-empty string$"]),
    ("import_negative_max_demos", "import-robomimic", ["--max_demos=-1"], [r"^--max_demos=-1: must be an integer >= 0$"]),
    # PushConfig
    ("push_repo_id_without_namespace", "push", ["--folder={folder}", "--repo_id=run"],
     [r"^--repo_id='run': must be 'user/name' or 'org/name'$"]),
    ("push_folder_is_a_file", "push", ["--folder={file}", "--repo_id=user/run"],
     [r"^--folder='.*a_file\.txt': must be a policy folder to upload, not a file$"]),
    ("push_empty_revision", "push", ["--folder={folder}", "--repo_id=user/run", "--revision="],
     [r"^--revision='': must be a branch name, or null for the default branch$"]),
    ("push_empty_commit_message", "push", ["--folder={folder}", "--repo_id=user/run", "--commit_message="],
     [r"^--commit_message='': must be a non-empty string$"]),
    # WandBConfig, TensorBoardConfig (--wandb.*, --tensorboard.*; lerobot_dfx/rl/tracking.py)
    ("wandb_unknown_mode", FI, ["--wandb.mode=bogus"], [r"^--wandb\.mode='bogus': must be one of 'online', 'offline', 'disabled'$"]),
    ("wandb_empty_project", FI, ["--wandb.project="], [r"^--wandb\.project='': must be a non-empty string$"]),
    ("wandb_project_with_a_slash", FI, ["--wandb.project=me/proj"],
     [r"^--wandb\.project='me/proj': must be a W&B project name: at most 128 characters, none of /\\#\?%:$"]),
    ("wandb_empty_entity", FI, ["--wandb.entity="], [r"^--wandb\.entity='': must be a non-empty string$"]),
    ("wandb_run_id_with_a_slash", FI, ["--wandb.run_id=a/b"],
     [r"^--wandb\.run_id='a/b': must be a W&B run id: not empty, no surrounding spaces, none of :;,#\?/', or null$"]),
    ("tensorboard_log_dir_is_a_file", FI, ["--tensorboard.log_dir={file}"],
     [r"^--tensorboard\.log_dir='.*a_file\.txt': must be a folder to write into, not an existing file$"]),
]
# Where each command writes, pointed at {out} so that "nothing was written" is checkable.
OUTPUT_ARGS = {"finetune": [], "eval": ["--episodes=1", "--n_envs=1", "--output={out}/eval.json"],
               "pretrain": ["--dataset.root={out}_no_demos", "--output_dir={out}"], "demos": ["--output_dir={out}"],
               "sweep": ["--output_dir={out}"], "report": ["--runs={folder}", "--out={out}"],
               "import-robomimic": ["--hdf5_path={file}", "--output_dir={out}"], "push": []}


@pytest.mark.parametrize("name,command,args,patterns", FIELD_CASES, ids=[c[0] for c in FIELD_CASES])
def test_config_field(name, command, args, patterns, base_dir, tmp_path, capsys):
    (tmp_path / "a_file.txt").write_text("the user's own file")
    user_folder(tmp_path / "a_folder")
    out = tmp_path / "out"
    values = dict(base=base_dir, out=out, file=tmp_path / "a_file.txt", folder=tmp_path / "a_folder")
    argv = finetune_args(base_dir, out, *[a for a in args if a.startswith("--algorithm.type")]) \
        if command == "finetune" else [command, f"--policy.path={base_dir}"] if command == "eval" else [command]
    # the case's own arguments come last: they override the defaults given here
    argv += [a.format(**values) for a in OUTPUT_ARGS[command] + args]
    before = snapshot(tmp_path)
    message = expect_error(*run(capsys, argv), command, *patterns)
    assert snapshot(tmp_path) == before and not out.exists(), message  # nothing written, nothing of the user's lost


# ---- 8. what the checks must not reject, and configs changed after they were made -------------------------------
# Every committed config passing the field checks: test_configs.test_config_file_parses (it parses each one, every
# run of a sweep as the finetune it launches, and validates it too).
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_every_default_passes_the_field_checks():
    from lerobot_dfx.agents.resfit import ResFiTConfig
    from lerobot_dfx.commands.demos import DemosConfig
    from lerobot_dfx.commands.evaluate import EvalConfig
    from lerobot_dfx.commands.finetune import FinetuneConfig
    from lerobot_dfx.commands.import_robomimic import RobomimicImportConfig
    from lerobot_dfx.commands.pretrain import PretrainConfig
    from lerobot_dfx.commands.report import ReportConfig
    from lerobot_dfx.commands.sweep import SweepConfig
    from lerobot_dfx.datasets.locomotion_demos import LocomotionDemosConfig
    from lerobot_dfx.exploration.explorers import ExplorerConfig
    from lerobot_dfx.hub.push import PushConfig
    from lerobot_dfx.viz.rerun_stream import RerunConfig

    for cls in (ResFiTConfig, ExplorerConfig, RerunConfig, EvalConfig, PretrainConfig, DemosConfig, SweepConfig,
                ReportConfig, RobomimicImportConfig, PushConfig, LocomotionDemosConfig, FinetuneConfig):
        cls()
    for mode in ("off", "spawn", "connect", "save"):
        RerunConfig(mode=mode)
    from lerobot_dfx.rl.tracking import TensorBoardConfig, WandBConfig

    for mode in (None, "online", "offline", "disabled"):  # enabled: wandb and tensorboard are installed (tracking extra)
        WandBConfig(enable=True, mode=mode, entity="me", run_id="run-2_a", notes="")
    TensorBoardConfig(enable=True, log_dir="")
    PretrainConfig().model.__class__(type="flow", num_inference_steps=50)  # flow: no DDIM schedule to exceed
    ResFiTConfig(layers=0, gradient_steps=0, offline_fraction=0.0, exploration_std=0.0, gamma=1.0, tau=1.0)
    assert ResFiTConfig().validate() == [] and ExplorerConfig().validate() == []


def test_configs_in_python_are_checked_when_made_and_again_when_changed(tmp_path):
    from lerobot_dfx.agents.resfit import ResFiTConfig
    from lerobot_dfx.commands.pretrain import PretrainConfig, pretrain
    from lerobot_dfx.exploration.explorers import ExplorerConfig
    from lerobot_dfx.validation import FieldError
    from lerobot_dfx.viz.rerun_stream import RerunConfig

    with pytest.raises(FieldError, match=r"^gamma=nan: must be a number in \(0, 1\]$"):
        ResFiTConfig(gamma=float("nan"))
    resfit, explorer = ResFiTConfig(), ExplorerConfig()
    resfit.tau, explorer.ridge = 0.0, -1.0
    assert resfit.validate() == [r"tau=0.0: must be a number in (0, 1]"]  # the lists finetune.py joins
    assert explorer.validate() == ["explorer.ridge=-1.0: must be a finite number > 0"]
    rerun = RerunConfig()
    rerun.every = 0
    with pytest.raises(FieldError, match=r"^rerun\.every must be >= 1, got 0$"):
        rerun.validate()
    cfg = PretrainConfig(output_dir=str(tmp_path / "o"), dataset=PretrainConfig().dataset.__class__(root=None))
    cfg.model.n_groups = 0
    with pytest.raises(FieldError, match=r"^model\.n_groups=0: must be an integer >= 1$"):
        pretrain(cfg)  # re-checked before anything is loaded or written
    assert not (tmp_path / "o").exists()


# scripts/make_locomotion_demos.py (its own argparse CLI over LocomotionDemosConfig): exit 2, one `error:` line.
LOCOMOTION_CASES = [
    ("negative_torch_threads", ["--torch_threads=-1"], r"^error: torch_threads=-1: must be an integer >= 1$"),
    ("negative_learning_starts", ["--learning_starts=-1"], r"^error: learning_starts=-1: must be an integer >= 0$"),
    ("zero_episodes", ["--episodes=0"], r"^error: episodes=0: must be an integer >= 1$"),
    ("negative_seed", ["--seed=-1"], r"^error: seed=-1: must be an integer >= 0$"),
    ("nan_action_noise", ["--action_noise=nan"], r"^error: action_noise=nan: must be a finite number >= 0$"),
    ("negative_log_every", ["--log_every=-5"], r"^error: log_every=-5: must be an integer >= 0$"),
    ("output_dir_is_a_file", ["--output_dir={file}"],
     r"^error: output_dir='.*a_file\.txt': must be a folder to write into, not an existing file$"),
]


@pytest.mark.parametrize("args,pattern", [c[1:] for c in LOCOMOTION_CASES], ids=[c[0] for c in LOCOMOTION_CASES])
def test_locomotion_demos_script_field(args, pattern, tmp_path, capsys):
    import importlib.util

    script = Path(__file__).resolve().parents[1] / "scripts" / "make_locomotion_demos.py"
    spec = importlib.util.spec_from_file_location("make_locomotion_demos", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    (tmp_path / "a_file.txt").write_text("the user's own file")
    before = snapshot(tmp_path)
    argv = [f"--output_dir={tmp_path / 'out'}", "--train_steps=1", *(a.format(file=tmp_path / "a_file.txt") for a in args)]
    assert module.main(argv) == 2
    assert re.search(pattern, capsys.readouterr().err.strip().splitlines()[-1])
    assert snapshot(tmp_path) == before and not (tmp_path / "out").exists()


# ---- 9. where outputs go, what config files hold, what the base allows (issue 28) ---------------------------------
# Every output path a command writes, in three places where nothing can be created: under a regular file (anywhere),
# in /proc (a virtual file system: Linux) and in a read-only folder (chmod; root writes there anyway: skipped as
# root). (id, command, field, arguments, kind of output); {out} is the output path, the other placeholders are
# existing inputs the command reads, so that only the output is wrong.
OUTPUT_CASES = [
    ("finetune_output_dir", FI, "output_dir", ["--output_dir={out}"], "folder"),
    ("finetune_tensorboard_log_dir", FI, "tensorboard.log_dir", ["--tensorboard.log_dir={out}"], "folder"),
    ("finetune_rerun_path", FI, "rerun.path", ["--rerun.mode=save", "--rerun.path={out}.rrd"], "file"),
    ("eval_output", "eval", "output", ["--policy.path={base}", "--episodes=1", "--n_envs=1", "--output={out}.json"],
     "file"),
    ("pretrain_output_dir", "pretrain", "output_dir", ["--dataset.root={folder}", "--output_dir={out}"], "folder"),
    ("demos_output_dir", "demos", "output_dir", ["--num_episodes=1", "--output_dir={out}"], "folder"),
    ("import_robomimic_output_dir", "import-robomimic", "output_dir", ["--hdf5_path={file}", "--output_dir={out}"],
     "folder"),
    ("report_out", "report", "out", ["--runs={folder}", "--out={out}"], "folder"),
    ("claims_out", "claims", "out", ["--spec={file}", "--out={out}.md"], "file"),
    ("claims_summary_out", "claims", "summary_out", ["--spec={file}", "--out={folder}/claims.md",
                                                     "--summary_out={out}.md"], "file"),
    ("sweep_output_dir", "sweep", "output_dir", ["--experiment={experiment}", "--output_dir={out}"], "folder"),
]
UNWRITABLE_PLACES = [
    pytest.param("under_a_file", id="under_a_file"),
    pytest.param("proc", id="proc", marks=pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="no /proc")),
    pytest.param("read_only", id="read_only", marks=pytest.mark.skipif(
        not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")),
]
WHY = {"under_a_file": r".*a_file\.txt is a file", "proc": r"nothing can be created in /proc \(.*\)",
       "read_only": r"nothing can be created in .*read_only \(Permission denied\)"}


@pytest.fixture()
def unwritable(request, tmp_path):
    """(place, a path under it where nothing can be created); a read-only folder is made writable again after."""
    place = request.param
    if place == "proc":
        yield place, Path("/proc/lerobot_dfx_test/out")
        return
    (tmp_path / "a_file.txt").write_text("the user's own file")
    if place == "under_a_file":
        yield place, tmp_path / "a_file.txt" / "out"
        return
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        yield place, folder / "out"
    finally:
        folder.chmod(0o755)


@pytest.mark.parametrize("unwritable", UNWRITABLE_PLACES, indirect=True)
@pytest.mark.parametrize("name,command,field,args,kind", OUTPUT_CASES, ids=[c[0] for c in OUTPUT_CASES])
def test_output_that_cannot_be_written(name, command, field, args, kind, unwritable, base_dir, tmp_path, capsys):
    place, out = unwritable
    (tmp_path / "a_file.txt").write_text("the user's own file")
    user_folder(tmp_path / "a_folder")
    values = dict(out=out, base=base_dir, file=tmp_path / "a_file.txt", folder=tmp_path / "a_folder",
                  experiment=sorted((CONFIGS / "experiments").glob("*.yaml"))[0])
    argv = finetune_args(base_dir, tmp_path / "run") if command == FI else [command]
    argv += [a.format(**values) for a in args]  # the case's arguments come last: they override finetune_args'
    path = next(a.split("=", 1)[1] for a in argv[::-1] if a.startswith(f"--{field}="))
    allowed = "a folder that can be created and written into" if kind == "folder" else "a file that can be written"
    before = snapshot(tmp_path)
    expect_error(*run(capsys, argv), command, f"^--{re.escape(field)}='{re.escape(path)}': must be {allowed}; "
                 f"{WHY[place]}$")
    assert snapshot(tmp_path) == before and not (tmp_path / "run").exists()  # refused before anything was written


def test_sweep_experiment_output_dir_that_cannot_be_created(tmp_path, capsys):
    (tmp_path / "a_file.txt").write_text("the user's own file")
    experiment = tmp_path / "exp.yaml"
    experiment.write_text(f"output_dir: {tmp_path / 'a_file.txt' / 'sweep'}\ntasks: [two_route]\npresets: [vanilla]\n"
                          "seeds: [0]\n")
    before = snapshot(tmp_path)
    expect_error(*run(capsys, ["sweep", f"--experiment={experiment}", "--jobs=1"]), "sweep",
                 r"^.*exp\.yaml: output_dir='.*a_file\.txt/sweep': must be a folder that can be created and written "
                 r"into; .*a_file\.txt is a file \(or pass --output_dir=<another folder>\)$")
    assert snapshot(tmp_path) == before


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_claims_results_folder_that_cannot_be_written(tmp_path, capsys):
    results = tmp_path / "results"
    (results / "runs").mkdir(parents=True)
    spec = tmp_path / "claims.yaml"
    spec.write_text(f"results: [{results}]\nclaims: [{{name: x, method: a, baseline: b}}]\n")
    results.chmod(0o555)
    try:
        expect_error(*run(capsys, ["claims", f"--spec={spec}", f"--out={tmp_path / 'claims.md'}"]), "claims",
                     r"claims\.yaml: results folder .*results cannot be written, so its report cannot be re-run "
                     r"\(nothing can be created in .*results \(Permission denied\)\); pass --rerun_reports=false")
    finally:
        results.chmod(0o755)
    assert not (tmp_path / "claims.md").exists()


# Every --config_path file (any command: one parser reads them) that parses but is not a mapping of the config's
# fields, or is not valid / readable. (id, command, file name, content (None: a folder), patterns); {file}: its path.
CONFIG_FILE_CASES = [
    ("a_list", "eval", "eval.yaml", "- 1\n- 2\n",
     [r"^config file .*eval\.yaml: expected a mapping with keys policy, task, env_kwargs, .*, \.\.\.; got list$"]),
    ("a_scalar", "eval", "eval.yaml", "3\n", [r"^config file .*eval\.yaml: expected a mapping with keys .*; got int$"]),
    ("empty", "eval", "eval.yaml", "", [r"^config file .*eval\.yaml: expected a mapping .*; got an empty file$"]),
    ("unknown_key", "eval", "eval.yaml", "episodez: 3\n",
     [r"^config file .*eval\.yaml: unknown field\(s\) episodez; EvalConfig has policy, task, env_kwargs, episodes"]),
    ("unknown_nested_key", "eval", "eval.yaml", "policy:\n  pth: x\n",
     [r"^config file .*eval\.yaml: policy: unknown field\(s\) pth; PolicyRef has path, revision$"]),
    ("wrong_type", "eval", "eval.yaml", "episodes: many\n",
     [r"^config file .*eval\.yaml: episodes: Couldn't parse 'many' into an int$"]),
    ("nested_config_not_a_mapping", "eval", "eval.yaml", "policy: 3\n",
     [r"^config file .*eval\.yaml: policy: got 3; expected a mapping of PolicyRef fields \(path, revision\)$"]),
    ("value_out_of_range", "eval", "eval.yaml", "episodes: 0\n",
     [r"^--episodes=0: must be an integer >= 1 \(set in config file .*eval\.yaml\)$"]),
    ("invalid_yaml", "eval", "eval.yaml", "episodes: [1\n",
     [r"^config file .*eval\.yaml: not valid YAML \(expected ',' or '\]', but got '<stream end>', line 2\)$"]),
    ("invalid_json", "eval", "eval.json", '{"episodes": 2',
     [r"^config file .*eval\.json: not valid JSON \(Expecting ',' delimiter, line 1 column 15\)$"]),
    ("not_text", "eval", "eval.yaml", b"\xff\xfe\x00 binary", [r"^config file .*eval\.yaml is not a text file"]),
    ("a_folder", "eval", "eval.yaml", None, [r"^config file .*eval\.yaml is a folder; expected a YAML or JSON file$"]),
    ("unknown_algorithm_type", FI, "finetune.yaml", "algorithm:\n  type: ppo\n",
     [r"^config file .*finetune\.yaml: algorithm: unknown type 'ppo'; choose from 'dsrl', 'resfit'$"]),
    ("unknown_algorithm_field", FI, "finetune.yaml", "algorithm:\n  hiden: 3\n",
     [r"^config file .*finetune\.yaml: algorithm: unknown field\(s\) hiden; DSRLConfig has hidden, layers, "]),
    ("choice_config_not_a_mapping", FI, "finetune.yaml", "exploration: maxq\n",
     [r"^config file .*finetune\.yaml: exploration: got maxq; expected a mapping of ExplorationConfig fields "
      r"\(type, m, p, "]),
    ("env_kwargs_not_a_mapping", FI, "finetune.yaml", "env_kwargs: 5\n",
     [r"^config file .*finetune\.yaml: env_kwargs: got 5; expected a dict\[str, Any\]$"]),
]


@pytest.mark.parametrize("name,command,file_name,content,patterns", CONFIG_FILE_CASES,
                         ids=[c[0] for c in CONFIG_FILE_CASES])
def test_config_file_that_is_not_a_mapping_of_fields(name, command, file_name, content, patterns, base_dir, tmp_path,
                                                     capsys):
    path = tmp_path / file_name
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    # every other input on the command line, except the fields the file sets (the command line would override them)
    argv = [a for a in finetune_args(base_dir, tmp_path / "run") if not a.startswith("--env_kwargs")] \
        if command == FI else ["eval", f"--policy.path={base_dir}", "--n_envs=1", "--output="]
    before = snapshot(tmp_path)
    expect_error(*run(capsys, [*argv, f"--config_path={path}"]), command, *patterns)
    assert snapshot(tmp_path) == before and not (tmp_path / "run").exists()


# The sweep's experiment YAML and the claims spec: the same file checks, then each key's type. (id, command, content,
# pattern); the sweep runs with --dry_run=true, so a case that got through would still launch nothing.
SPEC_FILE_CASES = [
    ("experiment_a_list", "sweep", "- two_route\n",
     r"^experiment .*spec\.yaml: expected a mapping with keys common, description, name, output_dir, presets, seeds, "
     r"tasks, variants; got list$"),
    ("experiment_empty", "sweep", "", r"^experiment .*spec\.yaml: expected a mapping .*; got an empty file$"),
    ("experiment_invalid_yaml", "sweep", "tasks: [two_route\n", r"^experiment .*spec\.yaml: not valid YAML \("),
    ("experiment_seeds_not_integers", "sweep", "tasks: [two_route]\npresets: [vanilla]\nseeds: [a]\n",
     r"^.*spec\.yaml: seeds=\['a'\]: must be a list of integers >= 0$"),
    ("experiment_presets_not_a_list", "sweep", "tasks: [two_route]\npresets: vanilla\nseeds: [0]\n",
     r"^.*spec\.yaml: presets='vanilla': must be a list of exploration presets, e\.g\. \[dfexpense, vanilla\]$"),
    ("experiment_common_not_a_mapping", "sweep", "tasks: [two_route]\npresets: [vanilla]\nseeds: [0]\ncommon: [1]\n",
     r"^.*spec\.yaml: common=\[1\]: must be a mapping of finetune fields$"),
    ("experiment_task_fields_not_a_mapping", "sweep", "tasks: {two_route: 3}\npresets: [vanilla]\nseeds: [0]\n",
     r"^.*spec\.yaml: tasks=\{'two_route': 3\}: must be a list of task names, or a mapping of task name -> finetune "
     r"fields for that task$"),
    ("claims_empty", "claims", "",
     r"^.*spec\.yaml: expected a mapping with keys results, claims, min_seeds, threshold; got an empty file$"),
    ("claims_not_text", "claims", b"\xff\xfe\x00", r"^.*spec\.yaml is not a text file"),
    ("claims_threshold_not_a_number", "claims", "results: [a]\nclaims: [{name: x, method: a, baseline: b}]\n"
     "threshold: high\n", r"^.*spec\.yaml: threshold='high': must be a number in \(0, 1\]$"),
]


@pytest.mark.parametrize("name,command,content,pattern", SPEC_FILE_CASES, ids=[c[0] for c in SPEC_FILE_CASES])
def test_experiment_and_claims_file_content(name, command, content, pattern, tmp_path, capsys):
    path = tmp_path / "spec.yaml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    argv = [f"--experiment={path}", "--dry_run=true"] if command == "sweep" else [
        f"--spec={path}", f"--out={tmp_path / 'claims.md'}"]
    before = snapshot(tmp_path)
    expect_error(*run(capsys, [command, *argv]), command, pattern)
    assert snapshot(tmp_path) == before


def test_checkpoint_config_that_is_not_a_mapping(base_dir, tmp_path, capsys):
    bad = tmp_path / "list_config"
    shutil.copytree(base_dir, bad)
    (bad / "config.json").write_text("[1, 2]")
    before = snapshot(bad)
    expect_error(*run(capsys, ["eval", f"--policy.path={bad}", *EVAL]), "eval",
                 r"^.*list_config/config\.json holds a list, not a mapping of policy config fields \(type, "
                 r"input_features, \.\.\.\); the checkpoint is corrupted$")
    assert snapshot(bad) == before


def test_truncated_hdf5_file(tmp_path, capsys):
    import h5py

    whole, cut = tmp_path / "whole.hdf5", tmp_path / "low_dim.hdf5"
    with h5py.File(whole, "w") as f:
        f.create_group("data").create_group("demo_0").create_dataset("actions", data=np.zeros((2000, 7)))
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])  # a copy cut short
    before = snapshot(tmp_path)
    expect_error(*run(capsys, ["import-robomimic", f"--hdf5_path={cut}", f"--output_dir={tmp_path / 'o'}"]),
                 "import-robomimic", r"^.*low_dim\.hdf5 cannot be read as HDF5 \(Unable to .*truncated file.*\); "
                 r"expected a complete robomimic low_dim\.hdf5 file$")
    assert snapshot(tmp_path) == before and not (tmp_path / "o").exists()


# Values that depend on the base, checked when it is loaded: before any env, run folder or training. The tiny base
# is DDIM with num_train_timesteps = 20, horizon 8, n_obs_steps 2.
MORE_STEPS = r"^--num_inference_steps=21: must be <= the base's num_train_timesteps = 20 \(DDIM takes at most one " \
             r"step per training timestep\)$"


@pytest.mark.parametrize("command", ["eval", "eval_of_a_run", FI])
def test_more_inference_steps_than_the_base_schedule_has(command, base_dir, run_dir, tmp_path, capsys):
    if command == FI:
        argv = finetune_args(base_dir, tmp_path / "run", "--num_inference_steps=21")
    else:
        argv = ["eval", f"--policy.path={run_dir if command == 'eval_of_a_run' else base_dir}", "--num_inference_steps=21",
                *EVAL]
    expect_error(*run(capsys, argv), FI if command == FI else "eval", MORE_STEPS)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("key,value,pattern", [
    ("num_inference_steps", 99, r"^.*bad_base/config\.json has num_inference_steps=99, outside \[1, num_train_timesteps "
                                r"= 20\] \(DDIM\); pass --num_inference_steps=<1\.\.20> or fix the checkpoint's config$"),
    ("n_action_steps", 8, r"^.*bad_base/config\.json has n_action_steps=8, outside \[1, horizon - n_obs_steps \+ 1 = "
                          r"7\]: the chunk would run past the predicted actions; the checkpoint's config is corrupted$"),
], ids=["own_inference_steps_beyond_the_schedule", "chunk_longer_than_the_horizon"])
def test_checkpoint_values_the_base_cannot_run(key, value, pattern, base_dir, tmp_path, capsys):
    bad = tmp_path / "bad_base"
    shutil.copytree(base_dir, bad)
    config = json.loads((bad / "config.json").read_text())
    (bad / "config.json").write_text(json.dumps({**config, key: value}))
    argv = ["eval", f"--policy.path={bad}", "--episodes=1", "--n_envs=1", "--output="]  # the checkpoint's own steps
    expect_error(*run(capsys, argv), "eval", pattern)


def test_the_inference_step_limit_is_the_samplers():
    # DDIM: at most num_train_timesteps (diffusers' DDIMScheduler.set_timesteps refuses more); the flow policy's Euler
    # integration takes any number of steps, more than its num_train_timesteps too.
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    from lerobot_dfx.errors import ConfigError
    from lerobot_dfx.policies.flow import FlowMatchingConfig
    from lerobot_dfx.policies.frozen_base import check_inference_steps

    flow, ddim = FlowMatchingConfig(), DiffusionConfig(num_train_timesteps=20)
    check_inference_steps(flow.num_train_timesteps + 50, flow)
    check_inference_steps(20, ddim)
    with pytest.raises(ConfigError, match=r"^--num_inference_steps=21: must be <= the base's num_train_timesteps = 20"):
        check_inference_steps(21, ddim)


# ---- export: a policy folder from a training checkpoint ----------------------------------------------------------
def test_export_of_a_folder_that_is_no_checkpoint(tmp_path, capsys):
    folder = user_folder(tmp_path / "notes")
    expect_error(*run(capsys, ["export", f"--checkpoint={folder}", f"--output_dir={tmp_path / 'out'}"]), "export",
                 "is neither a training checkpoint .* nor a run folder with checkpoints/", "checkpoints/last")
    assert not (tmp_path / "out").exists()


def test_export_of_a_checkpoint_outside_its_run_folder(run_dir, tmp_path, capsys):
    moved = tmp_path / "step"
    shutil.copytree(run_dir / "checkpoints" / "last", moved)
    expect_error(*run(capsys, ["export", f"--checkpoint={moved}", f"--output_dir={tmp_path / 'out'}"]), "export",
                 "no run_config.json above .*: export needs the checkpoint inside its finetune run folder")


def test_export_into_an_existing_folder(run_dir, tmp_path, capsys):
    out = user_folder(tmp_path / "mine")
    before = snapshot(out)
    expect_error(*run(capsys, ["export", f"--checkpoint={run_dir}", f"--output_dir={out}"]), "export",
                 "already exists; pass --overwrite=true to replace it or choose another")
    assert snapshot(out) == before
