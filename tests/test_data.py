"""In-memory training windows equal what LeRobotDataset's delta_timestamps give."""

from __future__ import annotations

import torch

from lerobot_dfx.datasets.lerobot_dataset import ChunkWindows, load_dataset


def test_windows_match_lerobot_delta_timestamps(demo_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    n_obs, horizon = 2, 8
    ds = load_dataset("local/test", str(demo_dataset))
    fps = ds.meta.fps
    ref = LeRobotDataset(
        "local/test", root=demo_dataset,
        delta_timestamps={
            "observation.state": [i / fps for i in range(1 - n_obs, 1)],
            "observation.environment_state": [i / fps for i in range(1 - n_obs, 1)],
            "action": [i / fps for i in range(1 - n_obs, 1 - n_obs + horizon)],
        },
    )
    windows = ChunkWindows(ds, n_obs, horizon)
    assert len(windows) == len(ref)
    ends = torch.nonzero(torch.diff(ds.hf_dataset.with_format("torch")[:]["episode_index"].reshape(-1))).reshape(-1)
    idx = torch.unique(torch.cat([torch.tensor([0, 1, len(ref) - 1]), ends, ends + 1, ends - 3]))
    ours = windows.gather(idx)
    for j, i in enumerate(idx.tolist()):
        item = ref[i]
        for key in ("observation.state", "observation.environment_state", "action"):
            torch.testing.assert_close(ours[key][j], item[key])
        assert torch.equal(ours["action_is_pad"][j], item["action_is_pad"])
