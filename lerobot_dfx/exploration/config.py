"""Exploration methods as draccus choice types, in LeRobot's style: `--exploration.type=maxq`, then any field
overridden as `--exploration.alpha=0.2`. Each registered type is one of the paper's methods, baselines or
ablations; its defaults are the method, and every type has the same fields.

    type                m  p  alpha  value  normalization  selection  scored by
    dfexpense           3  1  0.5    min    fleet          argmax     the critic ensemble (DF-ExpEnse)
    vanilla             1  0  -      -      -              -          nothing: one actor sample, executed (DSRL)
    maxq                3  0  0      min    fleet          argmax     the ensemble's value only
    maxq_bcsr           3  1  0      ...
    dfexpense_isolated  ... normalization agent (each agent on its own)
    dfexpense_nobcsr    p 0;  dfexpense_mean: value mean;  dfexpense_sample: softmax sampling (V-GPS-like)
    e3b_state, e3b_image, plan2explore: DF-ExpEnse's candidates scored by the baselines' own models
"""

from __future__ import annotations

from dataclasses import dataclass

import draccus

from lerobot_dfx.exploration.scoring import NORMALIZATIONS, SELECTIONS, VALUES, CandidateSpec
from lerobot_dfx.validation import at_least, finite, one_of, positive

INTERESTS = ("ensemble", "e3b", "plan2explore")


@dataclass
class ExplorationConfig(draccus.ChoiceRegistry):
    # Candidates per agent M, of which p are BC-SR samples (base fed N(0, I)); the p replace p of the M.
    m: int = 3
    p: int = 1
    # Weight of the critic disagreement d in e = v_bar + alpha * d_bar (0: Max-Q).
    alpha: float = 0.5
    # 'min' or 'mean' over the K heads for v.
    value: str = "min"
    # 'fleet' (over all N x M candidates), 'agent' (each agent's M: isolated agents) or 'none'.
    normalization: str = "fleet"
    # 'argmax' of e, or 'sample' from softmax(e / temperature) (V-GPS-like).
    selection: str = "argmax"
    # Softmax temperature of 'sample'.
    temperature: float = 1.0
    # What scores the candidates: 'ensemble' (the critic ensemble: DF-ExpEnse, Max-Q) or one of the baselines that
    # choose among the same candidates with their own models, 'e3b' or 'plan2explore' (see explorers.py).
    interest: str = "ensemble"

    @classmethod
    def default_choice_name(cls) -> str:
        return "dfexpense"  # --exploration.<field>=... without --exploration.type

    def __post_init__(self):
        at_least(self, "m", 1)
        at_least(self, "p", 0)
        if self.p > self.m:
            from lerobot_dfx.validation import FieldError

            raise FieldError("p", self.p, f"an integer in [0, m={self.m}] (the BC-SR candidates are among the M)")
        finite(self, "alpha")
        positive(self, "temperature")
        for name, allowed in (("value", VALUES), ("normalization", NORMALIZATIONS), ("selection", SELECTIONS),
                              ("interest", INTERESTS)):
            one_of(self, name, allowed)

    @property
    def type(self) -> str:
        """The registered name of this method ('custom' for a plain ExplorationConfig)."""
        return method_name(type(self))

    def spec(self) -> CandidateSpec:
        return CandidateSpec(self.m, self.p)

    @property
    def scored(self) -> bool:
        """Vanilla DSRL (one actor sample) executes its sample as-is: nothing to score."""
        return not (self.m == 1 and self.p == 0)


def method_name(config_class: type) -> str:
    try:
        return ExplorationConfig.get_choice_name(config_class)
    except (KeyError, ValueError):
        return "custom"


def methods() -> tuple[str, ...]:
    """The registered exploration types, in registration order."""
    return tuple(ExplorationConfig.get_known_choices())


def make_exploration(name: str, **overrides) -> ExplorationConfig:
    """The exploration config of a registered method, with some fields overridden."""
    from lerobot_dfx.validation import FieldError

    if name not in ExplorationConfig.get_known_choices():
        raise FieldError("exploration.type", name, "one of " + ", ".join(repr(m) for m in methods()))
    return ExplorationConfig.get_choice_class(name)(**overrides)


@ExplorationConfig.register_subclass("dfexpense")
@dataclass
class DFExpEnseConfig(ExplorationConfig):
    """DF-ExpEnse: M=3 (1 BC-SR + 2 actor), e = v_bar + 0.5 d_bar, v the min over heads, fleet normalization."""


@ExplorationConfig.register_subclass("vanilla")
@dataclass
class VanillaConfig(ExplorationConfig):
    """Plain DSRL: one actor sample, executed without scoring."""

    m: int = 1
    p: int = 0


@ExplorationConfig.register_subclass("maxq")
@dataclass
class MaxQConfig(ExplorationConfig):
    """The best of 3 actor samples by the ensemble's value (alpha 0, no BC-SR)."""

    p: int = 0
    alpha: float = 0.0


@ExplorationConfig.register_subclass("maxq_bcsr")
@dataclass
class MaxQBCSRConfig(ExplorationConfig):
    """Max-Q with a BC-SR candidate."""

    alpha: float = 0.0


@ExplorationConfig.register_subclass("dfexpense_isolated")
@dataclass
class DFExpEnseIsolatedConfig(ExplorationConfig):
    """Ablation: each agent normalizes over its own M candidates (no fleet)."""

    normalization: str = "agent"


@ExplorationConfig.register_subclass("dfexpense_nobcsr")
@dataclass
class DFExpEnseNoBCSRConfig(ExplorationConfig):
    """Ablation: no BC-SR candidate (3 actor samples)."""

    p: int = 0


@ExplorationConfig.register_subclass("dfexpense_mean")
@dataclass
class DFExpEnseMeanConfig(ExplorationConfig):
    """Ablation: v is the mean over the heads, not the min."""

    value: str = "mean"


@ExplorationConfig.register_subclass("dfexpense_sample")
@dataclass
class DFExpEnseSampleConfig(ExplorationConfig):
    """Ablation: the executed candidate is sampled from softmax(e / temperature) (V-GPS-like), not the argmax."""

    selection: str = "sample"


@ExplorationConfig.register_subclass("e3b_state")
@dataclass
class E3BStateConfig(ExplorationConfig):
    """E3B on a learned state embedding: e = v_bar + alpha * (elliptical bonus of the predicted next state)."""

    interest: str = "e3b"


@ExplorationConfig.register_subclass("e3b_image")
@dataclass
class E3BImageConfig(ExplorationConfig):
    """E3B on a frozen image encoder (--explorer.encoder=..., cameras in --env_kwargs)."""

    interest: str = "e3b"


@ExplorationConfig.register_subclass("plan2explore")
@dataclass
class Plan2ExploreConfig(ExplorationConfig):
    """Plan2Explore: the candidate a 5-model dynamics ensemble disagrees on most."""

    interest: str = "plan2explore"
