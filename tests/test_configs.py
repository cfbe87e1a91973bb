"""Every committed config file parses into its command's dataclass and passes validation."""

from __future__ import annotations

from pathlib import Path

import draccus
import pytest

from lerobot_dfx.demos import DemosConfig
from lerobot_dfx.evaluate import EvalConfig
from lerobot_dfx.pretrain import PretrainConfig

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
KINDS = {"demos": DemosConfig, "pretrain": PretrainConfig, "eval": EvalConfig}


@pytest.mark.parametrize("path", sorted(CONFIGS.rglob("*.yaml")), ids=lambda p: str(p.relative_to(CONFIGS)))
def test_config_file_parses(path):
    kind = next((k for k in KINDS if path.stem.startswith(k)), None)
    assert kind is not None, f"{path.name} does not name a command (demos*, pretrain*, eval*)"
    cfg = draccus.parse(KINDS[kind], config_path=str(path), args=[])
    cfg.validate()
