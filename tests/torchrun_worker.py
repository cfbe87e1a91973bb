"""torchrun's worker in tests/test_distributed_finetune.py: exactly `python -m lerobot_dfx ...`, except that in the
launch's first attempt the shard of rank DFX_TEST_STOP_RANK stops for good right after it wrote its first
checkpoint, so that the test kills it at a known point of the run (not a race against a timer)."""

from __future__ import annotations

import os
import runpy
import time

if os.environ.get("DFX_TEST_STOP_RANK") == os.environ.get("RANK") and \
        os.environ.get("TORCHELASTIC_RESTART_COUNT", "0") == "0":
    from lerobot_dfx.rl import checkpoint

    save_checkpoint = checkpoint.save_checkpoint

    def save_then_stop(*args, **kwargs):
        folder = save_checkpoint(*args, **kwargs)
        time.sleep(600)  # until the test's SIGKILL
        return folder

    checkpoint.save_checkpoint = save_then_stop

runpy.run_module("lerobot_dfx", run_name="__main__", alter_sys=True)
