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

`lerobot-dfx <command> --help` lists every field with its meaning. `lerobot-dfx --verbose <command> ...` also shows
other libraries' INFO lines, robosuite's warnings and the datasets library's progress bars (off by default).
"""

from __future__ import annotations

import json
import logging
import os
import sys
from contextlib import contextmanager

from draccus.argparsing import ArgumentParser
from draccus.help_formatter import SimpleHelpFormatter

from lerobot_dfx.allocator import keep_freed_memory
from lerobot_dfx.draccus_help import memoize_draccus_help
from lerobot_dfx.errors import DfxError

# Set to "1" while a command runs without --verbose (see `console`).
QUIET_ENV = "LEROBOT_DFX_QUIET"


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


def parse_config(config_class, argv: list[str], prog: str):
    """draccus.parse with its decoding errors as one-line ConfigErrors naming the argument (or the config file and
    its field) and what it expects."""
    import yaml
    from draccus.utils import DecodingError, ParsingError

    from lerobot_dfx.errors import ConfigError
    from lerobot_dfx.validation import FieldError

    memoize_draccus_help()
    parser = ArgumentParser(config_class=config_class, prog=prog, formatter_class=_HelpFormatter)
    parser.parser.error = _argparse_error
    source = _ConfigSource(config_class, argv)
    try:
        return parser.parse_args(argv)
    except FieldError as err:  # the top-level config's own field
        raise ConfigError(err.message("--") + source.suffix([err.field])) from err
    except DecodingError as err:
        key_path = [str(k) for k in err.key_path]
        if (field_err := _field_error(err)) is not None:  # a nested config's field: name it with its full path
            prefix = ".".join(key_path) + "."
            raise ConfigError(field_err.message(f"--{prefix}") + source.suffix((prefix + field_err.field).split(".")))\
                from err
        raise ConfigError(source.decoding_message(key_path, str(err.message))) from err
    except ParsingError as err:  # draccus's errors that name no field
        where = f"config file {source.path}: " if source.path is not None else ""
        raise ConfigError(f"{where}{str(err).splitlines()[0]}") from err
    except yaml.YAMLError as err:  # draccus reads every value as YAML, so the error names no field: find it
        bad = next((a for a in argv if a.startswith("--") and "=" in a and not _parses_as_yaml(a.split("=", 1)[1])),
                   "an argument")
        raise ConfigError(f"{bad} is not valid JSON/YAML ({getattr(err, 'problem', err)}); expected e.g. "
                          "--env_kwargs='{\"max_episode_steps\": 100}'") from err


class _ConfigSource:
    """Where a config's values came from: the command line, or the --config_path file (checked here to be a
    readable mapping of fields first), so that an error in a value names the file it is in."""

    def __init__(self, config_class, argv: list[str]):
        import dataclasses

        from lerobot_dfx.validation import config_mapping

        self.config_class, self.argv, self.path, self.data = config_class, argv, _config_path(argv), {}
        if self.path is not None and not any(a in ("-h", "--help") for a in argv):
            self.data = config_mapping(self.path, [f.name for f in dataclasses.fields(config_class)], "config file",
                                       load=_draccus_load)
            self.check_nested(config_class, self.data, [])

    def check_nested(self, cls, data: dict, key_path: list[str]) -> None:
        """A nested config in the file is a mapping of its fields (draccus would fail with no field named)."""
        import dataclasses
        import typing

        hints = typing.get_type_hints(cls)
        for key, value in data.items():
            sub = hints.get(key)
            if not (dataclasses.is_dataclass(sub) and isinstance(sub, type)):
                continue
            if not isinstance(value, dict):
                from lerobot_dfx.errors import ConfigError

                message = _plain_decoding_message(cls, [key], f"Failed when parsing value='{value}' into field")
                raise ConfigError(f"config file {self.path}: {'.'.join([*key_path, key])}: {message}")
            if "type" not in value:  # a choice type's fields depend on its type: draccus checks those
                self.check_nested(sub, value, [*key_path, key])

    def from_file(self, key_path: list[str]) -> bool:
        """The value at key_path was set by the config file, not on the command line."""
        if self.path is None:
            return False
        names = [".".join(key_path[:i]) for i in range(1, len(key_path) + 1)]
        if any(a.split("=", 1)[0] in (f"--{n}" for n in names) for a in self.argv):
            return False
        node = self.data
        for key in key_path:
            if not isinstance(node, dict) or key not in node:
                return False
            node = node[key]
        return True

    def suffix(self, key_path: list[str]) -> str:
        return f" (set in config file {self.path})" if self.from_file(key_path) else ""

    def decoding_message(self, key_path: list[str], message: str) -> str:
        message = _plain_decoding_message(self.config_class, key_path, message)
        field = ".".join(key_path)
        if self.path is not None and (not key_path or self.from_file(key_path)):
            return f"config file {self.path}: {field + ': ' if field else ''}{message}"
        return f"--{field}: {message}" if field else message


def _config_path(argv: list[str]) -> str | None:
    """The --config_path=FILE (or --config_path FILE) of argv, if any."""
    for i, arg in enumerate(argv):
        if arg.startswith("--config_path="):
            return arg.split("=", 1)[1]
        if arg == "--config_path" and i + 1 < len(argv):
            return argv[i + 1]
    return None


def _draccus_load(path):
    """The config file as draccus reads it (its YAML loader with !include, JSON, TOML by the suffix)."""
    from draccus.cfgparsing import load_config

    with open(path, encoding="utf-8") as f:
        return load_config(f, file=str(path))


def _field_type(config_class, key_path: list[str]):
    """The declared type of the field at key_path in config_class (None where the path leaves the dataclasses)."""
    import dataclasses
    import typing

    cls = config_class
    for key in key_path:
        if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
            return None
        cls = typing.get_type_hints(cls).get(key)
    return cls


def _plain_decoding_message(config_class, key_path: list[str], message: str) -> str:
    """draccus's decoding messages in one plain line: unknown fields list the known ones, a value where a nested
    config belongs names the config's fields (draccus prints its classes' reprs)."""
    import dataclasses
    import re

    cls = _field_type(config_class, key_path)
    unknown = re.match(r"The fields (.*) are not valid for (\w+)", message)
    if unknown and hasattr(cls, "get_known_choices"):  # a choice type: the class its `type` chose
        cls = next((c for c in cls.get_known_choices().values() if c.__name__ == unknown.group(2)), cls)
    known = [f.name for f in dataclasses.fields(cls)] if dataclasses.is_dataclass(cls) else []
    if known and hasattr(cls, "get_known_choices") and not unknown:  # its `type` field picks the class
        known.insert(0, "type")
    if unknown and known:
        return f"unknown field(s) {unknown.group(1).replace('`', '')}; {cls.__name__} has {', '.join(known)}"
    if value := re.match(r"Failed when parsing value='(.*?)' into field", message):
        if known:
            return f"got {value.group(1)}; expected a mapping of {cls.__name__} fields ({', '.join(known)})"
        if cls is not None:
            return f"got {value.group(1)}; expected a {str(cls).replace('typing.', '')}"
    if (choice := re.match(r"Couldn't find a choice class for '(.*)' in", message)) and hasattr(cls, "get_known_choices"):
        return f"unknown type {choice.group(1)!r}; choose from {', '.join(map(repr, cls.get_known_choices()))}"
    return message.splitlines()[0]


def _parses_as_yaml(value: str) -> bool:
    import yaml

    try:
        yaml.safe_load(value)
    except yaml.YAMLError:
        return False
    return True


def _demos(argv):
    from lerobot_dfx.commands.demos import DemosConfig, record_demos

    cfg = parse_config(DemosConfig, argv, "lerobot-dfx demos")
    summary = record_demos(cfg)
    print(json.dumps(summary, indent=2))


def _import_robomimic(argv):
    from lerobot_dfx.commands.import_robomimic import RobomimicImportConfig, import_robomimic

    cfg = parse_config(RobomimicImportConfig, argv, "lerobot-dfx import-robomimic")
    summary = import_robomimic(cfg)
    print(json.dumps(summary, indent=2))


def _pretrain(argv):
    from lerobot_dfx.commands.pretrain import PretrainConfig, pretrain

    cfg = parse_config(PretrainConfig, argv, "lerobot-dfx pretrain")
    summary = pretrain(cfg)
    last = summary["loss_history"][-1]
    print(f"saved {summary['output_dir']} ({summary['parameters']} parameters, final loss {last['loss']:.4f}, "
          f"{last['seconds']:.0f} s)")


def _eval(argv):
    from lerobot_dfx.commands.evaluate import EvalConfig, evaluate, format_report

    cfg = parse_config(EvalConfig, argv, "lerobot-dfx eval")
    report = evaluate(cfg)
    print(format_report(report))
    if cfg.output:
        print(f"report written to {cfg.output}")


def _finetune(argv):
    from lerobot_dfx.commands.finetune import FinetuneConfig, finetune

    cfg = parse_config(FinetuneConfig, argv, "lerobot-dfx finetune")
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

    cfg = parse_config(PushConfig, argv, "lerobot-dfx push")
    url = push(cfg)
    print(f"pushed {len(files_to_upload(cfg.folder))} files of {cfg.folder} to {url}")


def _export(argv):
    from lerobot_dfx.commands.export import ExportConfig, export

    cfg = parse_config(ExportConfig, argv, "lerobot-dfx export")
    summary = export(cfg)
    print(f"exported the policy at {summary['env_steps']} env steps ({summary['policy_mode']} mode) to "
          f"{summary['output_dir']}")


def _sweep(argv):
    from lerobot_dfx.commands.sweep import SweepConfig, sweep

    cfg = parse_config(SweepConfig, argv, "lerobot-dfx sweep")
    summary = sweep(cfg)
    print(json.dumps(summary, indent=2))
    if summary["failed"]:
        raise DfxError(f"{len(summary['failed'])} runs failed: {', '.join(summary['failed'])} (logs in "
                       f"{summary.get('output_dir', '')}/logs); run the sweep again to retry them")


def _report(argv):
    from lerobot_dfx.commands.report import ReportConfig, report

    cfg = parse_config(ReportConfig, argv, "lerobot-dfx report")
    summary = report(cfg)
    print(summary["markdown"])
    print(f"report of {summary['runs']} runs written to {summary['out']}")


def _claims(argv):
    from lerobot_dfx.commands.claims import ClaimsConfig, claims

    cfg = parse_config(ClaimsConfig, argv, "lerobot-dfx claims")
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
    "export": (_export, "a LeRobot policy folder from a training checkpoint (<run>/checkpoints/<step>|last)"),
    "sweep": (_sweep, "run a grid of finetune runs from configs/experiments/*.yaml, in parallel, resumable"),
    "report": (_report, "learning curves (PNG) and tables (Markdown) of finetune runs, over seeds"),
    "claims": (_claims, "re-run the reports of the result folders and judge the claims of configs/claims.yaml"),
}


def usage() -> str:
    lines = ["usage: lerobot-dfx [--verbose] <command> [--field=value ...] [--config_path=FILE]", "", "commands:"]
    width = max(10, *(len(name) for name in COMMANDS))
    lines += [f"  {name:<{width}} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "`lerobot-dfx <command> --help` explains every field. --verbose: also the INFO lines of other libraries,",
              "robosuite's warnings and the datasets library's progress bars (off by default)."]
    return "\n".join(lines)


def headless_rendering_default() -> None:
    """Without a display, MuJoCo's default (glfw) renderer fails on the first camera frame (evaluation videos,
    cameras) with an AttributeError deep in mujoco: render offscreen through EGL instead, unless the user chose."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def console_is_quiet() -> bool:
    """True while a lerobot-dfx command runs without --verbose (the env var reaches its env subprocesses too): the
    sources of third-party console noise (robosuite's logger, datasets' progress bars) check it."""
    return os.environ.get(QUIET_ENV) == "1"


@contextmanager
def console(verbose: bool):
    """The console of one command: lerobot-dfx's own INFO lines; other libraries' INFO lines, robosuite's warnings
    and datasets' progress bars only with --verbose. Silenced at their sources (the root log level; robosuite's
    logger and datasets' bars check `console_is_quiet`), only while the command runs: lerobot_dfx imported as a
    library leaves them as they are."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    ours, saved = logging.getLogger("lerobot_dfx"), os.environ.get(QUIET_ENV)
    level = ours.level
    ours.setLevel(logging.INFO)
    os.environ[QUIET_ENV] = "0" if verbose else "1"
    try:
        yield
    finally:
        ours.setLevel(level)
        if saved is None:
            os.environ.pop(QUIET_ENV, None)
        else:
            os.environ[QUIET_ENV] = saved


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    verbose = "--verbose" in argv  # before the command or among its arguments
    argv = [a for a in argv if a != "--verbose"]
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"lerobot-dfx: unknown command {command!r}\n\n{usage()}", file=sys.stderr)
        return 2
    headless_rendering_default()
    keep_freed_memory()  # CPU tensor ops reuse freed blocks instead of faulting in fresh pages (allocator.py)
    with console(verbose):
        try:
            COMMANDS[command][0](rest)
        except DfxError as err:
            print(f"lerobot-dfx {command}: error: {err}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
