"""`lerobot-dfx eval --videos=N`: the first N episodes as mp4 files, success or failure in the name."""

from __future__ import annotations

import json

import av
import numpy as np
import pytest

from lerobot_dfx.cli import main
from lerobot_dfx.envs import TASKS, TaskSpec, _two_route, make_vector_env
from lerobot_dfx.rl.rollout import run_episodes
from lerobot_dfx.rl.videos import EpisodeVideoRecorder

EIGHT_STEPS = '--env_kwargs={"max_episode_steps": 8}'


def decode(path):
    with av.open(str(path)) as container:
        return [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]


class StandStill:
    """A chunked policy that never moves (TwoRoute's point stays at its start)."""

    n_obs_steps = 1

    def act(self, observation):
        return np.zeros((next(iter(observation.values())).shape[0], 3, 2), dtype=np.float32)


@pytest.mark.parametrize("goal_radius, outcome, length", [(0.1, "failure", 8), (5.0, "success", 1)])
def test_videos_are_the_first_counted_episodes(tmp_path, goal_radius, outcome, length):
    venv = make_vector_env("two_route", 2, render_frames=True, max_episode_steps=8, goal_radius=goal_radius)
    venv = EpisodeVideoRecorder(venv, tmp_path / "videos", num_videos=2, num_episodes=3, fps=20, task="two_route")
    try:
        keys = tuple(venv.single_observation_space.spaces)
        results = run_episodes(StandStill(), venv, 3, seed=0, obs_keys=keys)
    finally:
        venv.close()
    names = sorted(p.name for p in (tmp_path / "videos").iterdir())
    assert names == [f"episode_00{k}_{outcome}.mp4" for k in range(2)]
    for k, name in enumerate(names):
        assert results[k].success == (outcome == "success") and results[k].length == length
        frames = decode(tmp_path / "videos" / name)
        assert len(frames) == length  # one frame per step, the last one after the final action
        assert frames[0].shape == (128, 128, 3)  # TwoRoute's top camera


def test_eval_writes_videos_next_to_its_report(tiny_base_dir, tmp_path):
    report = tmp_path / "eval" / "eval.json"
    assert main(["eval", f"--policy.path={tiny_base_dir}", "--episodes=3", "--n_envs=2", "--videos=2",
                 "--num_inference_steps=2", EIGHT_STEPS, f"--output={report}"]) == 0
    videos = json.loads(report.read_text())["videos"]
    paths = sorted((tmp_path / "eval" / "videos").iterdir())
    assert [v["path"] for v in videos] == [str(p) for p in paths] and len(paths) == 2
    for k, video in enumerate(videos):
        assert paths[k].name == f"episode_00{k}_{'success' if video['success'] else 'failure'}.mp4"
        assert len(decode(paths[k])) == video["length"] <= 8


def test_videos_zero_writes_nothing(tiny_base_dir, tmp_path):
    report = tmp_path / "eval.json"
    assert main(["eval", f"--policy.path={tiny_base_dir}", "--episodes=1", "--n_envs=1", "--videos=0",
                 "--num_inference_steps=2", EIGHT_STEPS, f"--output={report}"]) == 0
    assert not (tmp_path / "videos").exists()
    assert "videos" not in json.loads(report.read_text())


def test_a_task_without_a_camera_gets_a_one_line_error(tiny_base_dir, tmp_path, capsys):
    def no_render(render_mode=None, **kwargs):  # an env that renders nothing (a real robot, say)
        return _two_route(**kwargs)

    TASKS["no_camera"] = TaskSpec("no_camera", no_render, 20, "planar_point_ee", "TwoRoute without a renderer.")
    try:
        assert main(["eval", f"--policy.path={tiny_base_dir}", "--task=no_camera", "--episodes=1", "--n_envs=1",
                     "--videos=1", "--num_inference_steps=2", EIGHT_STEPS, f"--output={tmp_path / 'e.json'}"]) == 2
    finally:
        del TASKS["no_camera"]
    err = capsys.readouterr().err.strip()
    assert "videos=1" in err and "no camera" in err and "--videos=0" in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "videos").exists()


@pytest.mark.parametrize("args, message", [(["--videos=-1"], "videos=-1"), (["--videos=3"], "at most the number"),
                                           (["--videos=1", "--output="], "--output is empty")])
def test_bad_video_counts_are_refused(tiny_base_dir, args, message, capsys):
    assert main(["eval", f"--policy.path={tiny_base_dir}", "--episodes=2", *args]) == 2
    assert message in capsys.readouterr().err


def test_finetune_writes_videos_at_each_evaluation(tiny_base_dir, tmp_path):
    out = tmp_path / "run"
    assert main(["finetune", f"--base.path={tiny_base_dir}", f"--output_dir={out}", "--total_env_steps=16",
                 "--eval_every=16", "--eval_episodes=2", "--eval_n_envs=2", "--eval_videos=1", "--n_envs=2",
                 "--learning_starts=8", "--algorithm.hidden=16", "--algorithm.layers=1", "--algorithm.ensemble_size=2",
                 "--algorithm.batch_size=8", "--algorithm.noise_critic_steps=1", "--num_inference_steps=2",
                 EIGHT_STEPS]) == 0
    steps = [json.loads(line)["env_steps"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    written = sorted(p.relative_to(out / "videos").parent.as_posix() for p in (out / "videos").rglob("*.mp4"))
    kept = [f"heldout/{which}" for which in ("final", "best")]  # the kept policies' own episodes, at the end
    assert set(written) - set(kept) == {f"{s}/{m}" for s in steps for m in ("stochastic", "deterministic")}
    assert "heldout/final" in written
    for path in (out / "videos").rglob("*.mp4"):
        assert path.name.startswith("episode_000_") and 1 <= len(decode(path)) <= 8


def test_finetune_refuses_more_videos_than_eval_episodes(capsys):
    assert main(["finetune", "--eval_episodes=2", "--eval_videos=3"]) == 2
    assert "eval_videos" in capsys.readouterr().err
