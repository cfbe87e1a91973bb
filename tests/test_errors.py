"""Bad input gets a clear error naming what was wrong and what was expected."""

from __future__ import annotations

import json
import shutil

import pytest

from lerobot_dfx.errors import CheckpointError, DatasetError, FeatureMismatchError
from lerobot_dfx.policies.frozen_base import FrozenBase


def test_feature_mismatch_names_both_shapes(tiny_base):
    with pytest.raises(FeatureMismatchError) as err:
        tiny_base.check_compatible({"observation.state": (7,), "observation.environment_state": (4,)}, (3,))
    msg = str(err.value)
    assert "observation.state: the checkpoint expects (4,), the env gives (7,)" in msg
    assert "action: the checkpoint expects (2,), the env takes (3,)" in msg


def test_missing_observation_is_named(tiny_base):
    with pytest.raises(FeatureMismatchError, match="observation.environment_state.*no such observation"):
        tiny_base.check_compatible({"observation.state": (4,)}, (2,))


def test_missing_checkpoint_directory(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        FrozenBase.from_pretrained(tmp_path / "nope")


def test_folder_without_weights(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(CheckpointError, match="no model.safetensors"):
        FrozenBase.from_pretrained(tmp_path)


def test_corrupted_weights(tiny_base_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(tiny_base_dir, bad)
    weights = bad / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="corrupted"):
        FrozenBase.from_pretrained(bad)


def test_corrupted_config(tiny_base_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(tiny_base_dir, bad)
    (bad / "config.json").write_text('{"type": "diffusion", ')
    with pytest.raises(CheckpointError, match="not valid JSON"):
        FrozenBase.from_pretrained(bad)


def test_unsupported_policy_type(tiny_base_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(tiny_base_dir, bad)
    cfg = json.loads((bad / "config.json").read_text())
    cfg["type"] = "act"
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="unsupported policy type 'act'"):
        FrozenBase.from_pretrained(bad)


def test_hub_id_unreachable_offline_says_how_to_use_a_local_path(tmp_path, monkeypatch):
    import huggingface_hub.constants as hf_constants

    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(hf_constants, "HF_HUB_CACHE", str(tmp_path / "empty_cache"))
    with pytest.raises(CheckpointError) as err:
        FrozenBase.from_pretrained("someone/not-cached-policy")
    msg = str(err.value)
    assert "local directory" in msg and "HF_HUB_OFFLINE=1" in msg and "someone/not-cached-policy" in msg


def test_hub_id_loads_from_the_offline_cache(tiny_base_dir, tmp_path, monkeypatch):
    import huggingface_hub.constants as hf_constants

    # The layout huggingface_hub writes: models--{org}--{name}/snapshots/{commit}/..., refs/main -> commit.
    commit = "0123456789abcdef0123456789abcdef01234567"
    repo = tmp_path / "hub" / "models--someone--tiny-base"
    shutil.copytree(tiny_base_dir, repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(hf_constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    base = FrozenBase.from_pretrained("someone/tiny-base")
    assert base.noise_shape == (8, 2)


def test_dataset_folder_missing(tmp_path):
    from lerobot_dfx.datasets.lerobot_dataset import load_dataset

    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset("local/x", str(tmp_path / "none"))


def test_dataset_folder_not_a_lerobot_dataset(tmp_path):
    from lerobot_dfx.datasets.lerobot_dataset import load_dataset

    (tmp_path / "data.csv").write_text("a,b\n1,2\n")
    with pytest.raises(DatasetError, match="meta/info.json is missing"):
        load_dataset("local/x", str(tmp_path))


def test_empty_dataset(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_dfx.datasets.lerobot_dataset import load_dataset

    feats = {k: {"dtype": "float32", "shape": (4,), "names": None} for k in ("observation.state", "observation.environment_state")}
    feats["action"] = {"dtype": "float32", "shape": (2,), "names": None}
    ds = LeRobotDataset.create("local/empty", fps=20, features=feats, root=tmp_path / "empty", use_videos=False)
    ds.finalize()
    with pytest.raises(DatasetError, match="empty"):
        load_dataset("local/empty", str(tmp_path / "empty"))


def test_dataset_without_needed_features_lists_what_it_has(tmp_path):
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_dfx.datasets.lerobot_dataset import load_dataset

    feats = {"observation.state": {"dtype": "float32", "shape": (4,), "names": None},
             "action": {"dtype": "float32", "shape": (2,), "names": None}}
    ds = LeRobotDataset.create("local/partial", fps=20, features=feats, root=tmp_path / "p", use_videos=False)
    for _ in range(3):
        ds.add_frame({"observation.state": np.zeros(4, np.float32), "action": np.zeros(2, np.float32), "task": "t"})
    ds.save_episode()
    ds.finalize()
    with pytest.raises(DatasetError, match="lacks the features.*observation.environment_state.*it has: action"):
        load_dataset("local/partial", str(tmp_path / "p"))


def test_corrupted_dataset_metadata(demo_dataset, tmp_path):
    from lerobot_dfx.datasets.lerobot_dataset import load_dataset

    bad = tmp_path / "bad"
    shutil.copytree(demo_dataset, bad)
    (bad / "meta" / "info.json").write_text("{ not json")
    with pytest.raises(DatasetError, match="could not load"):
        load_dataset("local/test", str(bad))
