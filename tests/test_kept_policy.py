"""What a run keeps and shares: the best policy beside the final one, each with its own mode and held-out figure,
LeRobot's checkpoint layout and `lerobot-dfx export`, where the time went, and nothing local in pushed files."""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import pytest
from safetensors.torch import load_file

from lerobot_dfx.cli import main
from lerobot_dfx.rl.keeper import BestPolicyKeeper, candidate
from lerobot_dfx.timing import RunTimer, charge, use_timer


def _ev(k: int, n: int = 100, ret: float = 0.0, std: float = 0.0) -> dict:
    from lerobot_dfx.utils import wilson_interval

    return {"success_rate": k / n, "success_ci95": list(wilson_interval(k, n)), "return_mean": ret,
            "return_std": std, "episodes": n}


# ---- the keeper ----------------------------------------------------------------------------------------------------
def test_keeper_replaces_the_kept_policy_only_when_the_lower_bound_beats_its_figure():
    keeper = BestPolicyKeeper(["stochastic", "deterministic"])
    assert keeper.offer([candidate(0, "stochastic", _ev(40), "success")]).env_steps == 0
    # 0.50 over 100 episodes: Wilson lower bound 0.40 < 0.40 kept? (0.404 > 0.40) -> replaces; 0.48 does not
    assert keeper.offer([candidate(1, "stochastic", _ev(48), "success")]) is None
    won = keeper.offer([candidate(2, "stochastic", _ev(45), "success"), candidate(2, "deterministic", _ev(55), "success")])
    assert (won.env_steps, won.mode) == (2, "deterministic") and keeper.best.score == 0.55
    assert keeper.offer([candidate(3, "stochastic", _ev(60), "success")]) is None  # lower bound 0.50 < 0.55
    again = BestPolicyKeeper(["stochastic", "deterministic"], keeper.state())  # through a checkpoint
    assert again.best == keeper.best


def test_keeper_ties_go_to_the_first_mode_and_return_tasks_use_the_mean_bound():
    keeper = BestPolicyKeeper(["deterministic", "stochastic"])
    won = keeper.offer([candidate(0, "stochastic", _ev(50), "success"), candidate(0, "deterministic", _ev(50), "success")])
    assert won.mode == "deterministic"
    c = candidate(0, "stochastic", _ev(0, n=25, ret=10.0, std=5.0), "return")
    assert c.score == 10.0 and math.isclose(c.lower, 10.0 - 1.96 * 5.0 / 5.0)


# ---- the timer -----------------------------------------------------------------------------------------------------
def test_timer_charges_parts_to_the_open_phase_once_and_nothing_without_a_timer():
    timer = RunTimer()
    with charge("base"):  # no active timer: nothing to charge
        pass
    with use_timer(timer), timer.phase("collect"):
        with charge("env"):
            time.sleep(0.02)
            with charge("base"):  # inside another part: not charged twice
                time.sleep(0.2)
        with charge("base"):
            time.sleep(0.01)
    seconds, row = timer.totals(), timer.snapshot()
    assert seconds["collect/env"] >= 0.22 and 0.01 <= seconds["collect/base"] < 0.2
    assert seconds["collect"] >= seconds["collect/env"] + seconds["collect/base"]
    assert row["time_collect_frac"] == 1.0 and "time_learn_s" not in row
    start = time.perf_counter()
    with use_timer(timer), timer.phase("eval"):
        time.sleep(0.02)
        with timer.phase("save"), charge("base"):  # a phase inside another counts for itself
            time.sleep(0.03)
    total, seconds = time.perf_counter() - start, timer.totals()
    assert seconds["eval"] >= 0.02 and seconds["save"] >= 0.03 and seconds["save/base"] >= 0.03
    assert seconds["eval"] + seconds["save"] <= total + 1e-6  # not counted twice
    assert "eval/base" not in seconds
    with use_timer(timer), timer.phase("eval"):  # a snapshot inside a phase counts it so far, as its parts
        with charge("base"):
            time.sleep(0.02)
        inside = timer.snapshot()
        assert inside["time_eval_s"] >= inside["time_eval_base_s"] and inside["time_eval_s"] >= seconds["eval"] + 0.02 - 1e-3
    resumed = RunTimer(timer.totals())
    assert resumed.snapshot()["time_collect_s"] == row["time_collect_s"]


# ---- a finished run ------------------------------------------------------------------------------------------------
def test_a_run_keeps_its_best_and_final_policies_with_their_own_mode_and_held_out_figure(tiny_run):
    out = tiny_run.dir
    summary = json.loads((out / "summary.json").read_text())
    final, best = summary["policies"]["final"], summary["policies"]["best"]
    assert final["folder"] == "." and best["folder"] == "best"
    assert best["env_steps"] in (0, 40, 80) and final["env_steps"] == 80
    for entry in (final, best):
        assert entry["heldout"]["episodes"] == 2 and entry["figure_from"] == "held-out episodes"
        assert entry["success_rate"] == entry["heldout"]["success_rate"]
    for folder, entry in ((out, final), (out / "best", best)):
        config = json.loads((folder / "config.json").read_text())
        assert config["policy_mode"] == entry["mode"]
        card = (folder / "README.md").read_text()
        assert "## This policy" in card and f"from **{entry['env_steps']} env steps**" in card
        assert "2 held-out episodes" in card
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["best_env_steps"] == best["env_steps"]


def test_the_best_policy_loads_with_lerobot_dfx_eval(tiny_run, tmp_path):
    report = tmp_path / "best.json"
    assert main(["eval", f"--policy.path={tiny_run.dir / 'best'}", "--episodes=2", "--n_envs=2",
                 f"--output={report}"]) == 0
    assert json.loads(report.read_text())["episodes"] == 2


# LeRobot's evaluator as its console script runs it (lerobot.scripts.lerobot_eval:main: plugins, then the CLI), once per
# argument list, in one fresh process: each run pays LeRobot's imports (~5 s here) once for both folders.
LEROBOT_EVAL_EACH = (
    "import json, sys\n"
    "from lerobot.scripts.lerobot_eval import main\n"
    "for args in json.loads(sys.argv[1]):\n"
    "    sys.argv = ['lerobot-eval', *args]\n"
    "    main()\n"
)


def test_the_best_policy_and_a_checkpoints_policy_run_in_lerobot_eval(tiny_run, tmp_path):
    """LeRobot's own evaluator loads the kept best policy and a checkpoint's pretrained_model/ as they are."""
    import subprocess
    import sys

    from test_lerobot_env_types import plugin_env

    folders = {"best": tiny_run.dir / "best", "last": tiny_run.dir / "checkpoints" / "last" / "pretrained_model"}
    runs = [[f"--policy.path={folder}", "--policy.device=cpu", "--env.type=two_route", "--env.episode_length=6",
             "--eval.n_episodes=2", "--eval.batch_size=2", "--seed=0", f"--output_dir={tmp_path / name}"]
            for name, folder in folders.items()]
    proc = subprocess.run([sys.executable, "-c", LEROBOT_EVAL_EACH, json.dumps(runs)], capture_output=True, text=True,
                          timeout=540, env=plugin_env(tmp_path), cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    for name in folders:
        assert json.loads((tmp_path / name / "eval_info.json").read_text())["overall"]["n_episodes"] == 2, name


def test_every_run_says_where_its_time_went(tiny_run):
    rows = [json.loads(line) for line in (tiny_run.dir / "metrics.jsonl").read_text().splitlines()]
    last = rows[-1]
    for key in ("time_collect_s", "time_learn_s", "time_eval_s", "time_collect_env_s", "time_collect_base_s",
                "time_eval_env_s", "time_eval_base_s"):
        assert last[key] > 0, key
    assert "time_collect_scoring_s" in last  # dfexpense scores its candidates (a few ms in a run this small)
    assert sum(v for k, v in last.items() if k.endswith("_frac")) <= 1.0 + 1e-6
    for phase in ("collect", "eval"):  # a row is written during an evaluation: its parts and it, both so far
        assert sum(last.get(f"time_{phase}_{p}_s", 0) for p in ("base", "env", "scoring")) <= last[f"time_{phase}_s"]
    summary = json.loads((tiny_run.dir / "summary.json").read_text())
    assert summary["time"]["time_learn_s"] >= last["time_learn_s"]
    assert "## Where the time went" in (tiny_run.dir / "README.md").read_text()


def test_the_summary_records_the_machine_whose_arithmetic_made_the_curve(tiny_run):
    import torch

    machine = json.loads((tiny_run.dir / "summary.json").read_text())["machine"]
    assert machine["cpu_capability"] == torch.backends.cpu.get_cpu_capability() and machine["torch"] == torch.__version__
    assert machine["cpu"] and machine["cores"] >= 1


def test_checkpoints_follow_lerobots_layout_and_export_rebuilds_the_policy(tiny_run, tmp_path):
    last = tiny_run.dir / "checkpoints" / "last"
    assert last.is_symlink() and (last / "state.json").is_file()
    assert (last / "pretrained_model" / "config.json").is_file()
    out = tmp_path / "exported"
    assert main(["export", f"--checkpoint={last}", f"--output_dir={out}"]) == 0
    exported, final = load_file(out / "model.safetensors"), load_file(tiny_run.dir / "model.safetensors")
    assert exported.keys() == final.keys() and all((exported[k] == final[k]).all() for k in final)  # saved at the end
    assert main(["eval", f"--policy.path={out}", "--episodes=2", "--n_envs=2", f"--output={tmp_path / 'e.json'}"]) == 0
    assert main(["export", f"--checkpoint={last}", f"--output_dir={out}"]) == 2  # exists: not replaced


class LocalHub:
    """A stand-in for the Hub's API that stores what an upload would send in a folder of its own."""

    def __init__(self, root: Path):
        self.root = root

    def create_repo(self, repo_id, **kw):
        return f"https://huggingface.co/{repo_id}"

    def upload_folder(self, *, repo_id, folder_path, allow_patterns, ignore_patterns, **kw):
        from lerobot_dfx.hub.push import files_to_upload

        assert allow_patterns and ignore_patterns
        for rel in files_to_upload(folder_path):
            dst = self.root / repo_id / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(Path(folder_path) / rel, dst)


@pytest.mark.parametrize("which", ["best", "final"])
def test_nothing_local_in_what_a_push_uploads(tiny_run, tiny_base_dir, tmp_path, monkeypatch, which):
    from lerobot_dfx.hub.push import push_folder

    monkeypatch.setattr("huggingface_hub.constants.HF_HUB_OFFLINE", False)
    hub = LocalHub(tmp_path / "hub")
    folder = tiny_run.dir / "best" if which == "best" else tiny_run.dir
    push_folder(folder, "user/policy", token="hf_test", api=hub)
    sent = [p for p in (hub.root / "user/policy").rglob("*") if p.is_file()]
    names = {p.relative_to(hub.root / "user/policy").as_posix() for p in sent}
    assert {"config.json", "model.safetensors", "README.md", "train_config.json", "base/model.safetensors"} <= names
    assert not {"run_config.json", "summary.json"} & names and not any(n.startswith("best/") for n in names)
    local = {str(tiny_run.dir.resolve()), str(tiny_run.dir), str(tiny_base_dir.resolve()), str(Path.cwd()),
             str(tmp_path.resolve().parent)}
    for path in sent:
        text = path.read_bytes().decode("utf-8", errors="ignore")
        for needle in local:
            assert needle not in text, (path.name, needle)
    card = (hub.root / "user/policy" / "README.md").read_text()
    assert "--env.type=two_route" in card and "--config_path=train_config.json" in card


def test_the_shared_config_reproduces_the_run_from_its_folder(tiny_run):
    """train_config.json parses back into the run's config, with the bundled base and nothing local."""
    from lerobot_dfx.cli import parse_config
    from lerobot_dfx.commands.finetune import FinetuneConfig

    folder = tiny_run.dir / "best"
    shared = json.loads((folder / "train_config.json").read_text())
    assert shared["base"]["path"] == "base" and shared["output_dir"] == "" and shared["wandb"]["run_id"] is None
    cfg = parse_config(FinetuneConfig, [f"--config_path={folder / 'train_config.json'}"], "lerobot-dfx finetune")
    given = json.loads((tiny_run.dir / "run_config.json").read_text())["finetune_config"]
    same = {k for k in given if k not in ("base", "output_dir", "rerun")}
    assert {k: json.loads(json.dumps(cfg.as_dict()[k])) for k in same} == {k: given[k] for k in same}
