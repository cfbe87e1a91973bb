"""Evaluation videos: the first N episodes of a `run_episodes` evaluation as mp4 files, success or failure in the name.

Two small wrappers keep `run_episodes` as it is:

- `RenderFrames` (per env, innermost of the vector env's wrappers list): puts the env's `render()` after each step
  into `info["frame"]`, so with same-step autoreset the last frame of an ended episode arrives in
  `info["final_info"]["frame"]`, before the reset;
- `EpisodeVideoRecorder` (around the vector env): collects those frames per env index and writes each of the first
  N episodes that `run_episodes` counts (the same per-env quota) when it ends, then stops the rendering.

A video of an L-step episode has L frames: the scene after each action (the last one shows how it ended).
Video k is results[k] of `run_episodes`: `<folder>/episode_<k>_<success|failure>.mp4`.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from lerobot_dfx.errors import ConfigError


class RenderFrames(gym.Wrapper):
    """Adds the env's rendered RGB frame [H, W, 3] uint8 to every step's and reset's info (until stopped)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.rendering = True

    def set_rendering(self, on: bool) -> None:
        self.rendering = bool(on)

    def _with_frame(self, info: dict) -> dict:
        if not self.rendering:
            return info
        frame = self.env.render()
        if not isinstance(frame, np.ndarray) or frame.ndim != 3:
            return info  # no camera: the recorder says so at reset
        return {**info, "frame": np.ascontiguousarray(frame[..., :3], dtype=np.uint8)}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._with_frame(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._with_frame(info)


def write_mp4(path: Path, frames: list[np.ndarray], fps: int) -> None:
    """RGB frames [H, W, 3] uint8 as an H.264 mp4 (PyAV; odd sizes cropped by a pixel for yuv420p)."""
    import av

    h, w = (frames[0].shape[0] // 2) * 2, (frames[0].shape[1] // 2) * 2
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("libx264", rate=int(fps))
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        for image in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(image[:h, :w], format="rgb24")))
        container.mux(stream.encode())


class EpisodeVideoRecorder(gym.vector.VectorWrapper):
    """Writes the first `num_videos` of the `num_episodes` counted episodes as mp4 files under `folder`."""

    def __init__(self, env: gym.vector.VectorEnv, folder: str | Path, num_videos: int, num_episodes: int,
                 fps: int, task: str = ""):
        from lerobot_dfx.rl.rollout import episode_quota

        super().__init__(env)
        self.folder, self.num_videos, self.fps, self.task = Path(folder), num_videos, fps, task
        self.quota = episode_quota(num_episodes, env.num_envs)
        self.written: list[dict] = []  # {"path", "success", "length"} of each video written, in results order
        self._reset_counts()

    def expect(self, folder: str | Path, num_episodes: int) -> None:
        """The next evaluation's video folder and episode count (a held-out evaluation may run another count)."""
        from lerobot_dfx.rl.rollout import episode_quota

        self.folder, self.quota = Path(folder), episode_quota(num_episodes, self.num_envs)

    def _reset_counts(self) -> None:
        self.finished = np.zeros(self.num_envs, dtype=int)
        self.counted = 0  # episodes run_episodes has counted so far (the next one's results index)
        self.frames: list[list[np.ndarray]] = [[] for _ in range(self.num_envs)]

    def reset(self, **kwargs):
        self.env.call("set_rendering", self.num_videos > 0)  # stopped after the last evaluation's videos
        obs, info = self.env.reset(**kwargs)
        self._reset_counts()
        self.written = []
        if self.num_videos > 0 and "frame" not in info:
            raise ConfigError(f"videos={self.num_videos}: task {self.task!r} has no camera to record (its env's "
                              f"render() gives no RGB frame); use --videos=0")
        return obs, info

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        if self.counted < self.num_videos:
            self._collect(info, terminated | truncated, terminated)
        return obs, reward, terminated, truncated, info

    def _collect(self, info: dict, ended: np.ndarray, terminated: np.ndarray) -> None:
        from lerobot_dfx.rl.rollout import final_info_value

        for i in range(self.num_envs):
            if self.finished[i] >= self.quota[i]:
                continue  # run_episodes does not count this env's further episodes
            if ended[i]:
                self.frames[i].append(info["final_info"]["frame"][i].copy())
                success = bool(final_info_value(info, "is_success", i, default=terminated[i]))
                if self.counted < self.num_videos:
                    self._write(self.counted, self.frames[i], success)
                self.finished[i] += 1
                self.counted += 1
                self.frames[i] = []
            else:
                self.frames[i].append(info["frame"][i].copy())
        if self.counted >= self.num_videos:
            self.frames = [[] for _ in range(self.num_envs)]
            self.env.call("set_rendering", False)

    def _write(self, index: int, frames: list[np.ndarray], success: bool) -> None:
        path = self.folder / f"episode_{index:03d}_{'success' if success else 'failure'}.mp4"
        write_mp4(path, frames, self.fps)
        self.written.append({"path": str(path), "success": success, "length": len(frames)})
