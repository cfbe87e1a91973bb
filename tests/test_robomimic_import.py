"""`lerobot-dfx import-robomimic`: a small file in robomimic's hdf5 layout -> LeRobotDataset -> tiny pretrain."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from conftest import tiny_pretrain

from lerobot_dfx.cli import main
from lerobot_dfx.commands.import_robomimic import RobomimicImportConfig, import_robomimic
from lerobot_dfx.errors import ConfigError, DatasetError

LENGTHS = {"demo_0": 12, "demo_1": 17, "demo_2": 10, "demo_10": 14}  # demo_10 sorts after demo_2 (robomimic's order)
PROPRIO = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2}
OBJECT_DIM, ACTION_DIM = 10, 7


def write_robomimic(path, env_name="Lift", lengths=LENGTHS, mask=True, seed=0):
    """A robomimic-style low_dim.hdf5; returns {demo: {array name: values}} as written."""
    rng = np.random.default_rng(seed)
    written = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = sum(lengths.values())
        data.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": {"control_freq": 20}})
        for i, (name, n) in enumerate(lengths.items()):
            g = data.create_group(name)
            g.attrs["num_samples"] = n
            rewards = np.zeros(n)
            if i % 2 == 0:  # even demos succeed over their last 3 steps
                rewards[-3:] = 1.0
            dones = np.zeros(n, dtype=np.int64)
            dones[-1] = 1
            arrays = {"actions": rng.uniform(-1, 1, (n, ACTION_DIM)), "rewards": rewards, "dones": dones,
                      "states": rng.normal(size=(n, 32))}
            for key, value in arrays.items():
                g.create_dataset(key, data=value)
            for group in ("obs", "next_obs"):
                obs = g.create_group(group)
                for key, dim in {**PROPRIO, "object": OBJECT_DIM, "robot0_joint_pos": 7}.items():
                    value = rng.normal(size=(n, dim))
                    obs.create_dataset(key, data=value)
                    if group == "obs":
                        arrays[f"obs/{key}"] = value
            written[name] = arrays
        if mask:
            f.create_dataset("mask/train", data=np.array([b"demo_0", b"demo_10", b"demo_2"]))
            f.create_dataset("mask/valid", data=np.array([b"demo_1"]))
    return written


def read_dataset(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/test", root=root)
    return ds, ds.hf_dataset.with_format("numpy")[:]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    path = tmp_path_factory.mktemp("robomimic") / "low_dim.hdf5"
    return path, write_robomimic(path)


@pytest.fixture(scope="module")
def imported(source, tmp_path_factory):
    path, written = source
    out = tmp_path_factory.mktemp("imported") / "lift"
    summary = import_robomimic(RobomimicImportConfig(hdf5_path=str(path), output_dir=str(out), repo_id="local/test"),
                               progress=False)
    return out, summary


def test_import_matches_the_hdf5_arrays(source, imported):
    _, written = source
    out, summary = imported
    order = ["demo_0", "demo_1", "demo_2", "demo_10"]
    assert summary["demos"] == order and summary["episodes"] == 4 and summary["frames"] == sum(LENGTHS.values())
    assert (summary["state_dim"], summary["env_state_dim"], summary["action_dim"]) == (9, OBJECT_DIM, ACTION_DIM)
    assert summary["env_name"] == "Lift" and summary["demo_success_rate"] == 0.5
    ds, cols = read_dataset(out)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"].startswith("v3") and info["fps"] == 20 and info["robot_type"] == "panda"
    assert not list(out.rglob("*.mp4"))
    assert ds.meta.total_episodes == 4 and len(cols["index"]) == summary["frames"]
    episode = cols["episode_index"].reshape(-1)
    for i, name in enumerate(order):
        demo, rows = written[name], episode == i
        assert rows.sum() == LENGTHS[name]
        state = np.concatenate([demo[f"obs/{k}"] for k in PROPRIO], axis=1)  # eef_pos, eef_quat, gripper_qpos
        np.testing.assert_allclose(cols["observation.state"][rows], state, rtol=1e-6, atol=1e-6)
        env_state = cols["observation.environment_state"][rows]
        np.testing.assert_allclose(env_state, demo["obs/object"], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(cols["action"][rows], demo["actions"], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(cols["next.reward"][rows].reshape(-1), demo["rewards"])
        np.testing.assert_array_equal(cols["next.success"][rows].reshape(-1), demo["rewards"] > 0)
        done = cols["next.done"][rows].reshape(-1)
        assert done[-1] and not done[:-1].any()
        np.testing.assert_array_equal(cols["frame_index"][rows].reshape(-1), np.arange(LENGTHS[name]))
    assert ds[0]["task"] == "Lift the cube."


def test_filter_key_and_max_demos_select_demos(source, tmp_path):
    path, written = source
    summary = import_robomimic(RobomimicImportConfig(hdf5_path=str(path), output_dir=str(tmp_path / "train"),
                                                     repo_id="local/test", filter_key="train"), progress=False)
    assert summary["demos"] == ["demo_0", "demo_2", "demo_10"] and summary["filter_key"] == "train"
    _, cols = read_dataset(tmp_path / "train")
    np.testing.assert_allclose(cols["action"][:12], written["demo_0"]["actions"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(cols["action"][12:22], written["demo_2"]["actions"], rtol=1e-6, atol=1e-6)
    summary = import_robomimic(RobomimicImportConfig(hdf5_path=str(path), output_dir=str(tmp_path / "valid"),
                                                     filter_key="valid"), progress=False)
    assert summary["demos"] == ["demo_1"] and summary["frames"] == LENGTHS["demo_1"]
    summary = import_robomimic(RobomimicImportConfig(hdf5_path=str(path), output_dir=str(tmp_path / "two"),
                                                     max_demos=2), progress=False)
    assert summary["demos"] == ["demo_0", "demo_1"]


def test_state_keys_order_is_kept(source, tmp_path):
    path, written = source
    keys = ("robot0_gripper_qpos", "robot0_joint_pos")
    summary = import_robomimic(RobomimicImportConfig(hdf5_path=str(path), output_dir=str(tmp_path / "ds"),
                                                     state_keys=keys, max_demos=1), progress=False)
    assert summary["state_dim"] == 9
    _, cols = read_dataset(tmp_path / "ds")
    expected = np.concatenate([written["demo_0"][f"obs/{k}"] for k in keys], axis=1)
    np.testing.assert_allclose(cols["observation.state"], expected, rtol=1e-6, atol=1e-6)


def test_cli_import(source, tmp_path, capsys):
    path, _ = source
    out = tmp_path / "cli"
    assert main(["import-robomimic", f"--hdf5_path={path}", f"--output_dir={out}", "--task=robomimic_lift",
                 "--filter_key=valid", "--state_keys=[robot0_eef_pos,robot0_eef_quat,robot0_gripper_qpos]"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 1 and (out / "meta" / "info.json").is_file()
    # An existing output is an error (status 2) and stays untouched.
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    assert main(["import-robomimic", f"--hdf5_path={path}", f"--output_dir={out}"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    assert main(["import-robomimic", f"--hdf5_path={path}", f"--output_dir={out}", "--overwrite=true"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 4


def _cfg(path, tmp_path, **kw):
    return RobomimicImportConfig(hdf5_path=str(path), output_dir=str(tmp_path / "out"), **kw)


def test_bad_inputs_raise_clear_errors(source, tmp_path):
    path, _ = source
    with pytest.raises(DatasetError, match="does not exist"):
        import_robomimic(_cfg(tmp_path / "missing.hdf5", tmp_path), progress=False)
    text = tmp_path / "notes.hdf5"
    text.write_text("not hdf5")
    with pytest.raises(DatasetError, match="not an HDF5 file"):
        import_robomimic(_cfg(text, tmp_path), progress=False)
    empty = tmp_path / "empty.hdf5"
    with h5py.File(empty, "w") as f:
        f.create_group("other")
    with pytest.raises(DatasetError, match="no 'data' group.*other"):
        import_robomimic(_cfg(empty, tmp_path), progress=False)
    with pytest.raises(DatasetError, match="lacks robot1_eef_pos; available obs keys: object, robot0_eef_pos"):
        import_robomimic(_cfg(path, tmp_path, state_keys=("robot0_eef_pos", "robot1_eef_pos")), progress=False)
    with pytest.raises(DatasetError, match="lacks cube_pos"):
        import_robomimic(_cfg(path, tmp_path, env_state_key="cube_pos"), progress=False)
    with pytest.raises(ConfigError, match="filter key '50_percent'.*available filter keys: train, valid"):
        import_robomimic(_cfg(path, tmp_path, filter_key="50_percent"), progress=False)
    no_mask = tmp_path / "no_mask.hdf5"
    write_robomimic(no_mask, lengths={"demo_0": 10}, mask=False)
    with pytest.raises(ConfigError, match="no mask/ group"):
        import_robomimic(_cfg(no_mask, tmp_path, filter_key="train"), progress=False)
    with pytest.raises(ConfigError, match="'Lift' demos.*'PickPlaceCan'"):
        import_robomimic(_cfg(path, tmp_path, task="robomimic_can"), progress=False)
    assert import_robomimic(_cfg(path, tmp_path, task="robomimic_can", allow_env_mismatch=True, max_demos=1),
                            progress=False)["episodes"] == 1
    with pytest.raises(ConfigError, match="not a robosuite task"):
        import_robomimic(_cfg(path, tmp_path / "x", task="two_route"), progress=False)
    with pytest.raises(ConfigError, match="unknown task"):
        import_robomimic(_cfg(path, tmp_path / "x", task="nope"), progress=False)
    ragged = tmp_path / "ragged.hdf5"
    write_robomimic(ragged, lengths={"demo_0": 10, "demo_1": 11})
    with h5py.File(ragged, "a") as f:
        del f["data/demo_1/rewards"]
        f["data/demo_1/rewards"] = np.zeros(9)
    with pytest.raises(DatasetError, match="demo_1 has inconsistent lengths: actions=11, rewards=9"):
        import_robomimic(_cfg(ragged, tmp_path / "y"), progress=False)
    assert not (tmp_path / "y" / "out").exists()  # a bad file writes nothing


def test_bad_file_leaves_an_existing_output_untouched(imported, tmp_path):
    out, _ = imported
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    bad = tmp_path / "bad.hdf5"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(DatasetError, match="not an HDF5 file"):
        import_robomimic(RobomimicImportConfig(hdf5_path=str(bad), output_dir=str(out), overwrite=True), progress=False)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before


def test_imported_dataset_trains(imported, tmp_path):
    out, _ = imported
    base = tiny_pretrain(out, tmp_path / "base", steps=5)
    cfg = json.loads((base / "config.json").read_text())
    assert cfg["input_features"]["observation.state"]["shape"] == [9]
    assert cfg["input_features"]["observation.environment_state"]["shape"] == [OBJECT_DIM]
    assert cfg["output_features"]["action"]["shape"] == [ACTION_DIM]
    assert (base / "model.safetensors").is_file()
