"""The `lerobot-dfx` command: subcommands in LeRobot's CLI style (draccus dataclass configs).

    lerobot-dfx finetune [--field=value ...] [--config_path=configs/....yaml]
    lerobot-dfx demos    [...]
    lerobot-dfx import-robomimic --hdf5_path=low_dim.hdf5 --task=robomimic_lift --output_dir=...
    lerobot-dfx pretrain [...]
    lerobot-dfx eval     [...]
    lerobot-dfx push     --folder=outputs/finetune/<run> --repo_id=user/name [--private=true]
    lerobot-dfx sweep    --experiment=configs/experiments/<name>.yaml [--jobs=2]
    lerobot-dfx report   --runs=outputs/sweeps/<name> --out=docs/results/<name>
    lerobot-dfx claims   --spec=configs/claims.yaml --out=docs/results/claims.md

`lerobot-dfx <command> --help` lists every field with its meaning.
"""

from __future__ import annotations

import json
import logging
import os
import sys

from draccus.argparsing import ArgumentParser
from draccus.help_formatter import SimpleHelpFormatter

from lerobot_dfx.allocator import keep_freed_memory
from lerobot_dfx.errors import DfxError


class _HelpFormatter(SimpleHelpFormatter):
    """draccus's help formatter, with field comments taken literally: argparse would %-format them, and a comment
    that says "10% of" would crash `--help`."""

    def _expand_help(self, action):
        return self._get_help_string(action).replace("%(default)s", str(action.default))


def _argparse_error(message: str):
    """argparse's own errors (an unknown choice, an unknown flag) as one-line ConfigErrors, not a usage dump."""
    from lerobot_dfx.errors import ConfigError

    raise ConfigError(message.replace("argument ", "", 1))


def _field_error(err: Exception):
    """The FieldError a nested config raised while draccus decoded it, if any."""
    from lerobot_dfx.validation import FieldError

    while err is not None and not isinstance(err, FieldError):
        err = err.__cause__ or err.__context__
    return err


def _parse(config_class, argv: list[str], prog: str):
    """draccus.parse with its decoding errors as one-line ConfigErrors naming the argument and what it expects."""
    import yaml
    from draccus.utils import DecodingError

    from lerobot_dfx.errors import ConfigError
    from lerobot_dfx.validation import FieldError

    parser = ArgumentParser(config_class=config_class, prog=prog, formatter_class=_HelpFormatter)
    parser.parser.error = _argparse_error
    try:
        return parser.parse_args(argv)
    except FieldError as err:  # the top-level config's own field
        raise ConfigError(err.message("--")) from err
    except DecodingError as err:
        path = ".".join(str(k) for k in err.key_path)
        if (field_err := _field_error(err)) is not None:  # a nested config's field: name it with its full path
            raise ConfigError(field_err.message(f"--{path}.")) from err
        raise ConfigError(f"--{path}: {str(err.message).splitlines()[0]}") from err
    except yaml.YAMLError as err:  # draccus reads every value as YAML, so the error names no field: find it
        bad = next((a for a in argv if a.startswith("--") and "=" in a and not _parses_as_yaml(a.split("=", 1)[1])),
                   "an argument")
        raise ConfigError(f"{bad} is not valid JSON/YAML ({getattr(err, 'problem', err)}); expected e.g. "
                          "--env_kwargs='{\"max_episode_steps\": 100}'") from err
    except FileNotFoundError as err:
        raise ConfigError(f"config file {err.filename} does not exist; expected --config_path=<an existing YAML "
                          "file>") from err


def _parses_as_yaml(value: str) -> bool:
    import yaml

    try:
        yaml.safe_load(value)
    except yaml.YAMLError:
        return False
    return True


def _demos(argv):
    from lerobot_dfx.commands.demos import DemosConfig, record_demos

    cfg = _parse(DemosConfig, argv, "lerobot-dfx demos")
    summary = record_demos(cfg)
    print(json.dumps(summary, indent=2))


def _import_robomimic(argv):
    from lerobot_dfx.commands.import_robomimic import RobomimicImportConfig, import_robomimic

    cfg = _parse(RobomimicImportConfig, argv, "lerobot-dfx import-robomimic")
    summary = import_robomimic(cfg)
    print(json.dumps(summary, indent=2))


def _pretrain(argv):
    from lerobot_dfx.commands.pretrain import PretrainConfig, pretrain

    cfg = _parse(PretrainConfig, argv, "lerobot-dfx pretrain")
    summary = pretrain(cfg)
    last = summary["loss_history"][-1]
    print(f"saved {summary['output_dir']} ({summary['parameters']} parameters, final loss {last['loss']:.4f}, "
          f"{last['seconds']:.0f} s)")


def _eval(argv):
    from lerobot_dfx.commands.evaluate import EvalConfig, evaluate, format_report

    cfg = _parse(EvalConfig, argv, "lerobot-dfx eval")
    report = evaluate(cfg)
    print(format_report(report))
    if cfg.output:
        print(f"report written to {cfg.output}")


def _finetune(argv):
    from lerobot_dfx.commands.finetune import FinetuneConfig, finetune

    cfg = _parse(FinetuneConfig, argv, "lerobot-dfx finetune")
    summary = finetune(cfg)
    if summary.get("rank", 0):  # a distributed fleet's other shards: rank 0 reports the run
        print(f"shard {summary['rank']} done at {summary['env_steps']} fleet env steps")
        return
    key = "eval_return" if summary["metric"] == "return" else "eval_success_rate"
    print(f"{summary['preset']}: {key.replace('_', ' ')} {summary['initial_' + key]:.3f} -> "
          f"{summary['final_' + key]:.3f} after {summary['env_steps']} env steps "
          f"({summary['updates']} updates, {summary['wall_s']:.0f} s); saved {summary['output_dir']}")


def _push(argv):
    from lerobot_dfx.hub.push import PushConfig, files_to_upload, push

    cfg = _parse(PushConfig, argv, "lerobot-dfx push")
    url = push(cfg)
    print(f"pushed {len(files_to_upload(cfg.folder))} files of {cfg.folder} to {url}")


def _sweep(argv):
    from lerobot_dfx.commands.sweep import SweepConfig, sweep

    cfg = _parse(SweepConfig, argv, "lerobot-dfx sweep")
    summary = sweep(cfg)
    print(json.dumps(summary, indent=2))
    if summary["failed"]:
        raise DfxError(f"{len(summary['failed'])} runs failed: {', '.join(summary['failed'])} (logs in "
                       f"{summary.get('output_dir', '')}/logs); run the sweep again to retry them")


def _report(argv):
    from lerobot_dfx.commands.report import ReportConfig, report

    cfg = _parse(ReportConfig, argv, "lerobot-dfx report")
    summary = report(cfg)
    print(summary["markdown"])
    print(f"report of {summary['runs']} runs written to {summary['out']}")


def _claims(argv):
    from lerobot_dfx.commands.claims import ClaimsConfig, claims

    cfg = _parse(ClaimsConfig, argv, "lerobot-dfx claims")
    summary = claims(cfg)
    print(summary["summary"])
    print(f"{len(summary['rows'])} claim rows written to {summary['out']} and {summary['summary_out']}")


COMMANDS = {
    "finetune": (_finetune, "DSRL-NA finetuning with DF-ExpEnse exploration (the main job)"),
    "demos": (_demos, "record scripted-expert episodes as a LeRobotDataset"),
    "import-robomimic": (_import_robomimic, "convert a robomimic low_dim.hdf5 into a LeRobotDataset"),
    "pretrain": (_pretrain, "behaviour-clone a diffusion (or flow) policy on a LeRobotDataset"),
    "eval": (_eval, "success rate (95% interval) and return of a policy"),
    "push": (_push, "upload a finetuned policy folder to the Hugging Face Hub"),
    "sweep": (_sweep, "run a grid of finetune runs from configs/experiments/*.yaml, in parallel, resumable"),
    "report": (_report, "learning curves (PNG) and tables (Markdown) of finetune runs, over seeds"),
    "claims": (_claims, "re-run the reports of the result folders and judge the claims of configs/claims.yaml"),
}


def usage() -> str:
    lines = ["usage: lerobot-dfx <command> [--field=value ...] [--config_path=FILE]", "", "commands:"]
    width = max(10, *(len(name) for name in COMMANDS))
    lines += [f"  {name:<{width}} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "`lerobot-dfx <command> --help` explains every field."]
    return "\n".join(lines)


def headless_rendering_default() -> None:
    """Without a display, MuJoCo's default (glfw) renderer fails on the first camera frame (evaluation videos,
    cameras) with an AttributeError deep in mujoco: render offscreen through EGL instead, unless the user chose."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"lerobot-dfx: unknown command {command!r}\n\n{usage()}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    headless_rendering_default()
    keep_freed_memory()  # CPU tensor ops reuse freed blocks instead of faulting in fresh pages (allocator.py)
    try:
        COMMANDS[command][0](rest)
    except DfxError as err:
        print(f"lerobot-dfx {command}: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
