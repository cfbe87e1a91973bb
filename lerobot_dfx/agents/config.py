"""Finetuning algorithms as draccus choice types, in LeRobot's style: `--algorithm.type=dsrl` (DSRL-NA, the default)
or `--algorithm.type=resfit`, their hyperparameters as `--algorithm.<field>` (see DSRLConfig and ResFiTConfig)."""

from __future__ import annotations

from dataclasses import dataclass

import draccus


@dataclass
class AlgorithmConfig(draccus.ChoiceRegistry):
    @classmethod
    def default_choice_name(cls) -> str:
        return "dsrl"  # --algorithm.<field>=... without --algorithm.type

    @property
    def type(self) -> str:
        return self.get_choice_name(type(self))


def algorithms() -> tuple[str, ...]:
    import lerobot_dfx.agents.dsrl  # noqa: F401  (registers dsrl)
    import lerobot_dfx.agents.resfit  # noqa: F401  (registers resfit)

    return tuple(AlgorithmConfig.get_known_choices())


def make_agent(cfg: AlgorithmConfig, dims: dict, device=None):
    """The agent of an algorithm config for a base of dims (obs_dim, noise_shape, chunk_dim: see agent_dims), on
    `device` (None: the CPU)."""
    from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent
    from lerobot_dfx.agents.resfit import ResFiTAgent, ResFiTConfig

    if isinstance(cfg, DSRLConfig):
        return DSRLNAAgent(dims["obs_dim"], tuple(dims["noise_shape"]), dims["chunk_dim"], cfg, device)
    if isinstance(cfg, ResFiTConfig):
        return ResFiTAgent(dims["obs_dim"], tuple(dims["noise_shape"]), dims["chunk_dim"], cfg, device)
    raise TypeError(f"no agent for {type(cfg).__name__}")
