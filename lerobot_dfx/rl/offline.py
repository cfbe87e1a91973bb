"""Demo transitions for offline/online mixing: a LeRobotDataset cut into decision rows like the collector's.

Each row is one executed chunk of n_action_steps demo actions starting at frame t (every start offset within a
chunk is used, so every frame starts a row): the observation history at t through the base's conditioning, the
actions t..t+n-1 in the base's normalized action space, the rewards summed over them, and the history at t+n as the
next observation. A chunk that reaches the episode's last frame ends the episode: terminal when the demo ended in
success (`next.success` on its last frame), else truncated (a time limit); its next observation is the last frame's
(LeRobotDatasets do not store the observation after the last action). n-step rows come from the same
`NStepAccumulator` as online experience, so both sides of a mixed batch mean the same thing.
"""

from __future__ import annotations

import torch

from lerobot_dfx.datasets.lerobot_dataset import ACTION, ChunkWindows
from lerobot_dfx.devices import randn
from lerobot_dfx.errors import DatasetError
from lerobot_dfx.rl.buffer import ReplayBuffer
from lerobot_dfx.rl.nstep import NStepAccumulator

REWARD, SUCCESS = "next.reward", "next.success"


def demo_decision_rows(dataset, base, batch: int = 2048) -> dict[str, torch.Tensor]:
    """One-step decision rows of every chunk start in the dataset, ordered by (start offset, episode, frame)."""
    for key in (REWARD, SUCCESS):
        if key not in dataset.meta.features:
            raise DatasetError(f"demo dataset {dataset.root} has no {key!r} column, needed for offline RL rows; it has "
                               f"{', '.join(sorted(dataset.meta.features))}")
    n_act = base.n_action_steps
    windows = ChunkWindows(dataset, base.n_obs_steps, base.n_obs_steps - 1 + n_act, obs_keys=tuple(base.observation_keys))
    hf = dataset.hf_dataset.with_format("torch")[:]
    reward = hf[REWARD].float().reshape(-1)
    success = hf[SUCCESS].bool().reshape(-1)
    first, last = windows.first, windows.last
    frames = torch.arange(len(windows))
    offset = (frames - first) % n_act
    order = torch.argsort(offset * len(windows) + frames, stable=True)  # offset-major, then episode order and time
    t = frames[order]
    end = torch.minimum(t + n_act - 1, last[order])  # last frame the chunk executes
    ended = t + n_act - 1 >= last[order]
    steps = torch.arange(n_act)
    in_chunk = (t[:, None] + steps) <= end[:, None]
    rewards = (reward[(t[:, None] + steps).clamp(max=len(windows) - 1)] * in_chunk).sum(-1)
    next_index = torch.where(ended, last[order], t + n_act)
    terminal = ended & success[last[order]]

    obs, next_obs, chunks = [], [], []
    for i in range(0, len(t), batch):
        now, nxt = windows.gather(t[i : i + batch]), windows.gather(next_index[i : i + batch])
        obs.append(base.condition({k: now[k] for k in base.observation_keys}))
        next_obs.append(base.condition({k: nxt[k] for k in base.observation_keys}))
        chunks.append(base.from_env_action(now[ACTION][:, base.n_obs_steps - 1 :]).flatten(1))
    rows = {
        "obs": torch.cat(obs), "next_obs": torch.cat(next_obs), "chunk": torch.cat(chunks),
        "noise": torch.zeros(len(t), base.horizon * base.action_dim), "reward": rewards,
        "terminal": terminal, "truncated": ended & ~terminal, "executed": in_chunk.sum(-1),
        "nsteps": torch.ones(len(t), dtype=torch.long), "agent": torch.zeros(len(t), dtype=torch.long),
    }
    # Within one start offset the rows of an episode chain decision after decision and its last row ends it, so
    # n-step windows never cross episodes.
    return rows


def demo_replay(dataset, base, n_step: int, gamma: float, base_chunks: bool = False,
                generator: torch.Generator | None = None) -> ReplayBuffer:
    """The demo dataset as a replay buffer of n-step decision rows; with `base_chunks` (ResFiT's
    base_chunks='stored') each row also keeps a_base(s) and a_base(s') for its own w ~ N(0, I) draws, made here once
    (`with_base_chunks`), so that both halves of a mixed batch carry the same fields."""
    rows = demo_decision_rows(dataset, base)
    rows = NStepAccumulator(n_step, gamma, n_agents=1).add(rows)
    if rows is None:
        raise DatasetError(f"demo dataset {dataset.root} gives no transitions")
    rows.pop("agent")
    if base_chunks:
        rows = with_base_chunks(rows, base, generator)
    buffer = ReplayBuffer(len(rows["reward"]), rows["obs"].shape[1], rows["noise"].shape[1], rows["chunk"].shape[1],
                          device=base.device, distill_pairs=1 if base_chunks else 0,
                          next_chunks=base_chunks)  # mixed into the online batches on the learner's device
    buffer.add(**rows)
    if base_chunks:
        bootstraps = (~buffer.data["terminal"]).nonzero().squeeze(-1)  # a terminal row never bootstraps
        buffer.set_next_chunks(bootstraps, rows["next_chunk"].to(buffer.device)[bootstraps], made=0)
    return buffer


@torch.no_grad()
def with_base_chunks(rows: dict[str, torch.Tensor], base, generator: torch.Generator | None = None,
                     batch: int = 512) -> dict[str, torch.Tensor]:
    """The rows with a_base(s) = pi_dp(s, w) as one distillation pair (`distill_noise` w, `distill_chunk`) and
    a_base(s') = pi_dp(s', w') (`next_chunk`), w and w' ~ N(0, I) drawn from `generator`, through the base in
    batches of `batch` rows."""
    n, chunk_dim = len(rows["reward"]), base.n_action_steps * base.action_dim
    w = randn((n, 2, *base.noise_shape), generator, base.device)  # [n, (s, s'), H, A]
    conds = torch.stack([rows["obs"], rows["next_obs"]], 1).to(base.device)  # [n, 2, C]
    chunks = torch.cat([base.sample_conditioned(conds[i : i + batch].flatten(0, 1), w[i : i + batch].flatten(0, 1))
                        for i in range(0, n, batch)]).reshape(n, 2, chunk_dim)
    return {**rows, "distill_noise": w[:, :1].flatten(2), "distill_chunk": chunks[:, :1], "next_chunk": chunks[:, 1]}
