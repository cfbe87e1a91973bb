"""RL agents that steer a frozen base: DSRL-NA (noise actor)."""

from .dsrl import DSRLConfig, DSRLNAAgent, NoiseActor

__all__ = ["DSRLConfig", "DSRLNAAgent", "NoiseActor"]
