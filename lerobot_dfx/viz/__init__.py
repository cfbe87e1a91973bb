"""Live inspection of runs: streaming DF-ExpEnse exploration to Rerun (see docs/rerun.md)."""

from lerobot_dfx.viz.rerun_stream import (
    MODES,
    RerunConfig,
    RerunStream,
    attach_collector,
    exploration_blueprint,
    load_scalars,
    path_model,
)

__all__ = ["MODES", "RerunConfig", "RerunStream", "attach_collector", "exploration_blueprint", "load_scalars",
           "path_model"]
