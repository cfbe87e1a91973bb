"""Config parsing with draccus's own help-text lookup and with lerobot_dfx.draccus_help's memoized one, side by
side in one process, in turn, round by round.

    .venv/bin/python scripts/bench_config_parse.py [--rounds 20]

What is parsed: `lerobot-dfx finetune --config_path=configs/dsrl/lift_cpu.yaml` (lerobot_dfx.cli.parse_config, as
the command line does) and the built-in base's LeRobot config (`PreTrainedConfig.from_pretrained`, as loading a base
or saving a finetuned policy does). Both sides parse after a warm-up, so neither pays first-use costs (imports,
draccus's own cache of class sources). Prints each side's median milliseconds per parse, then
`config parse speedup: <x>x` (the two parses' summed medians, draccus's over the memoized).
"""

from __future__ import annotations

import argparse
import statistics
import time


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return 1000 * (time.perf_counter() - t0)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=20)
    args = parser.parse_args()

    from draccus.wrappers import docstring
    from lerobot.configs import PreTrainedConfig

    import lerobot_dfx.policies.flow  # noqa: F401  (registers LeRobot's policy types, as a finetune does)
    from lerobot_dfx.cli import parse_config
    from lerobot_dfx.commands.finetune import FinetuneConfig
    from lerobot_dfx.draccus_help import memoize_draccus_help

    memoize_draccus_help()
    lookups = {"draccus's": docstring.get_attribute_docstring.__wrapped__, "memoized": docstring.get_attribute_docstring}
    parses = {
        "finetune command": lambda: parse_config(FinetuneConfig, ["--config_path=configs/dsrl/lift_cpu.yaml"],
                                                 "lerobot-dfx finetune"),
        "base config": lambda: PreTrainedConfig.from_pretrained("lerobot_dfx/bases/two_route"),
    }
    ms = {(side, name): [] for side in lookups for name in parses}
    for r in range(args.rounds + 1):
        for side, lookup in lookups.items():
            docstring.get_attribute_docstring = lookup
            for name, parse in parses.items():
                t = timed(parse)
                if r:  # round 0 warms both sides up
                    ms[side, name].append(t)
    docstring.get_attribute_docstring = lookups["memoized"]
    medians = {key: statistics.median(v) for key, v in ms.items()}
    for side in lookups:
        print(f"{side:>9} help lookup: " + ", ".join(f"{name} {medians[side, name]:6.1f} ms" for name in parses)
              + f" (median of {args.rounds} rounds)")
    total = {side: sum(medians[side, name] for name in parses) for side in lookups}
    print(f"config parse speedup: {total["draccus's"] / total['memoized']:.2f}x")


if __name__ == "__main__":
    main()
