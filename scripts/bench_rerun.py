"""Benchmark of the Rerun stream's cost on collection: FleetCollector.step on the built-in task (dfexpense, no
updates) with --rerun.mode=off and with mode=save at the default rate, side by side in one run.

The two collectors are timed in alternating blocks of env steps (same base, same agent, same seeds), so that
load from other processes on the machine hits both alike; the ratio is of the summed times.

    .venv/bin/python scripts/bench_rerun.py [--base outputs/bases/two_route] [--every 10] [--blocks 8]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_foundation import make_base  # noqa: E402

from lerobot_dfx.agents.dsrl import DSRLConfig, DSRLNAAgent  # noqa: E402
from lerobot_dfx.envs import make_vector_env  # noqa: E402
from lerobot_dfx.exploration.config import make_exploration  # noqa: E402
from lerobot_dfx.policies.finetuned import agent_dims  # noqa: E402
from lerobot_dfx.rl.collector import FleetCollector  # noqa: E402
from lerobot_dfx.viz.rerun_stream import RerunConfig, RerunStream, attach_collector  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default="outputs/bases/two_route")
    parser.add_argument("--steps", type=int, default=4, help="DDIM steps (the finetune default is 4)")
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--every", type=int, default=RerunConfig.every, help="rerun.every (default: the config's)")
    parser.add_argument("--blocks", type=int, default=8, help="alternating timed blocks per mode")
    parser.add_argument("--block-steps", type=int, default=40, help="fleet env steps per block")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    base, source = make_base(args.base, args.steps)
    dims = agent_dims(base)
    agent = DSRLNAAgent(dims["obs_dim"], base.noise_shape, dims["chunk_dim"], DSRLConfig())
    agent.eval()
    exploration = make_exploration("dfexpense")
    out = Path(tempfile.mkdtemp(prefix="bench_rerun_"))
    collectors, streams = {}, {}
    for mode in ("off", "save"):
        c = FleetCollector(make_vector_env("two_route", args.n_envs), base, agent, exploration, seed=0)
        c.reset()
        cfg = RerunConfig(mode=mode, every=args.every, path=str(out / "bench.rrd"))
        streams[mode] = RerunStream(cfg, run_dir=out, task="two_route", n_agents=args.n_envs)
        attach_collector(streams[mode], c)
        collectors[mode] = c
    print(f"base: {source}; DDIM {base.num_inference_steps}; fleet {args.n_envs}; dfexpense (M=3, p=1, "
          f"K={DSRLConfig().ensemble_size}); rerun.every={args.every}; "
          f"torch threads {torch.get_num_threads()}")
    for c in collectors.values():  # warm-up
        for _ in range(8):
            c.step()
    total = {"off": 0.0, "save": 0.0}
    for _ in range(args.blocks):
        for mode, c in collectors.items():
            t = time.perf_counter()
            for _ in range(args.block_steps):
                c.step()
            total[mode] += time.perf_counter() - t
    for s in streams.values():
        s.close()
    steps = args.blocks * args.block_steps * args.n_envs
    for mode in total:
        print(f"rerun {mode:>4}: {steps / total[mode]:8.1f} env steps/s "
              f"({total[mode] / (args.blocks * args.block_steps) * 1e3:.2f} ms per fleet step)")
    size = (out / "bench.rrd").stat().st_size
    print(f"ratio save / off (time): {total['save'] / total['off']:.3f}x; "
          f"rounds logged: {streams['save'].logged_rounds} of "
          f"{streams['save'].rounds}; .rrd size {size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
