"""Tiny end-to-end run of the "medium" locomotion demos: SB3 expert -> LeRobotDataset -> BC pretraining."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("mujoco")

from conftest import tiny_pretrain  # noqa: E402

from lerobot_dfx.datasets.locomotion_demos import SUMMARY_NAME, LocomotionDemosConfig, make_locomotion_demos  # noqa: E402


def _tiny(out, **kw):
    return LocomotionDemosConfig(task="hopper", algo="sac", train_steps=200, learning_starts=100, episodes=2,
                                 output_dir=str(out), repo_id="local/test", seed=7, log_every=0, **kw)


def sb3_temp_dirs() -> set:
    import tempfile
    from pathlib import Path

    return set(Path(tempfile.gettempdir()).glob("SB3-*"))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("loco") / "hopper"
    before = sb3_temp_dirs()
    made = make_locomotion_demos(_tiny(out), verbose=False)
    assert sb3_temp_dirs() <= before  # SB3 left no logger folder of its own in the temp dir
    return out, made


def test_dataset_matches_summary_and_trains(tiny_run, tmp_path):
    from lerobot_dfx.datasets.lerobot_dataset import load_dataset

    out, summary = tiny_run
    assert (out / "expert" / "sac_hopper.zip").is_file()
    assert json.loads((out / SUMMARY_NAME).read_text())["frames"] == summary["frames"]
    ds = load_dataset("local/test", str(out))
    assert ds.meta.total_episodes == 2 and ds.meta.total_frames == summary["frames"]
    assert ds.meta.features["observation.state"]["shape"] in ([5], (5,))
    assert ds.meta.features["observation.environment_state"]["shape"] in ([6], (6,))
    data = ds.hf_dataset.with_format("numpy")[:]
    ep = np.asarray(data["episode_index"]).reshape(-1)
    reward = np.asarray(data["next.reward"], dtype=np.float64).reshape(-1)
    done = np.asarray(data["next.done"]).reshape(-1)
    for i in range(2):
        assert reward[ep == i].sum() == pytest.approx(summary["episode_returns"][i], rel=1e-5, abs=1e-4)
        assert (ep == i).sum() == summary["episode_lengths"][i]
        assert done[ep == i][-1] and not done[ep == i][:-1].any()
    assert summary["expert_return_mean"] == pytest.approx(np.mean(summary["episode_returns"]))
    first = np.stack([np.asarray(data["action"])[ep == i][0] for i in range(2)])
    np.testing.assert_allclose(first, np.asarray(summary["first_actions"]), atol=1e-6)
    tiny_pretrain(out, tmp_path / "base", steps=5)
    assert (tmp_path / "base" / "model.safetensors").is_file()


def test_same_seed_same_actions_and_expert_reuse(tiny_run, tmp_path):
    out, summary = tiny_run
    again = make_locomotion_demos(_tiny(tmp_path / "again"), verbose=False)
    np.testing.assert_allclose(again["first_actions"], summary["first_actions"], atol=1e-6)
    assert again["episode_returns"] == pytest.approx(summary["episode_returns"])
    reused = make_locomotion_demos(_tiny(tmp_path / "reused", expert_path=summary["expert_path"]), verbose=False)
    assert reused["train_seconds"] is None and reused["train_steps"] == 200
    np.testing.assert_allclose(reused["first_actions"], summary["first_actions"], atol=1e-6)


def test_existing_output_needs_overwrite(tiny_run):
    from lerobot_dfx.errors import ConfigError

    out, _ = tiny_run
    with pytest.raises(ConfigError, match="already exists"):
        make_locomotion_demos(_tiny(out), verbose=False)
