"""Resumable finetuning: crash-safe training checkpoints made only of safetensors and JSON (never pickle).

A checkpoint is a folder `run_dir/checkpoints/step_<step:09d>/` holding `state.safetensors` (every tensor and
numpy array of the state) and `state.json` (the rest of the state, with placeholders naming those tensors), so
loading a checkpoint from an untrusted source cannot execute code. `latest.json` names the newest checkpoint, and so
does the symlink `checkpoints/last`. A finetune also writes the policy as it stood into the checkpoint, in
`pretrained_model/` (LeRobot's layout: `checkpoints/<step>/pretrained_model`, `checkpoints/last/pretrained_model`
load with `lerobot-eval --policy.path=`); `lerobot-dfx export` makes a policy folder of any checkpoint.

Crash safety: a checkpoint is written into a `*.tmp-<pid>` folder, fsynced, then renamed into place (a rename is
atomic), and only then does `latest.json` (replaced atomically as well) point to it. A crash at any moment leaves
the previous checkpoint or the new one loadable; leftovers are recognised by `.tmp-` in their name and removed at
the next load. One process writes to a run folder at a time.

The JSON skeleton is plain JSON where it can be; anything JSON cannot hold exactly is a one-key object whose key
starts with `$`: `{"$tensor": name}`, `{"$ndarray": name}`, `{"$tuple": [...]}`, `{"$float": "nan"}` and
`{"$dict": [[key, value], ...]}` (dicts with non-string keys, e.g. an optimizer's int-keyed `state`).
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from lerobot_dfx.errors import CheckpointError
from lerobot_dfx.rl.buffer import ReplayBuffer

__all__ = [
    "CheckpointError", "flatten_state", "unflatten_state", "save_checkpoint", "load_latest_checkpoint",
    "agent_state", "load_agent_state", "load_buffer_state", "rng_state", "set_rng_state", "generator_state",
    "set_generator_state",
]

FORMAT = "lerobot_dfx.rl.checkpoint/1"
TENSORS_FILE, META_FILE, LATEST_FILE, LAST_LINK = "state.safetensors", "state.json", "latest.json", "last"
LEFTOVER_MARK = ".tmp-"
STEP_DIR = re.compile(r"^step_(\d{9,})$")
_TAG = "$"


# ---- flattening: nested state <-> (flat tensor dict, JSON skeleton) ------------------------------------------------
def flatten_state(obj: Any) -> tuple[dict[str, Tensor], Any]:
    """Split a nested state into tensors for safetensors and a JSON-able skeleton that references them by name.

    Accepts dicts, lists, tuples, None, bool, int (any size), float (nan/inf included), str, torch tensors and
    numpy arrays; raises TypeError naming the path of anything else. Tensors are moved to the CPU, and cloned
    where safetensors would refuse them (non-contiguous, or sharing memory with an earlier tensor).
    """
    tensors: dict[str, Tensor] = {}
    meta = _encode(obj, "", tensors, set())
    return tensors, meta


def unflatten_state(tensors: dict[str, Tensor], meta: Any) -> Any:
    """Inverse of `flatten_state`: same nesting, key types (int keys stay int), tuples, numpy arrays and values.

    Tensors come back on the CPU (module/optimizer `load_state_dict` moves them to their parameters' device);
    OrderedDicts come back as dicts (a state_dict's `_metadata` versions are not kept). Raises ValueError on a skeleton that names a missing tensor or an unknown tag.
    """
    return _decode(meta, tensors)


def _encode(obj: Any, path: str, tensors: dict[str, Tensor], storages: set[int]) -> Any:
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else {"$float": repr(obj)}
    if isinstance(obj, Tensor):
        return {"$tensor": _add_tensor(obj.detach().cpu(), path, tensors, storages)}
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError(f"cannot checkpoint {path or 'state'}: numpy arrays of Python objects are not supported")
        array = torch.from_numpy(np.array(obj, copy=True, order="C"))  # a copy: never shares memory with a tensor
        return {"$ndarray": _add_tensor(array, path, tensors, storages)}
    if isinstance(obj, (list, tuple)):
        items = [_encode(v, f"{path}/{i}", tensors, storages) for i, v in enumerate(obj)]
        return {"$tuple": items} if isinstance(obj, tuple) else items
    if isinstance(obj, dict):
        if all(isinstance(k, str) and not k.startswith(_TAG) for k in obj):
            return {k: _encode(v, f"{path}/{k}", tensors, storages) for k, v in obj.items()}
        return {"$dict": [[_encode_key(k, path), _encode(v, f"{path}/{k}", tensors, storages)] for k, v in obj.items()]}
    raise TypeError(f"cannot checkpoint {path or 'state'}: unsupported type {type(obj).__name__} (expected dict, "
                    "list, tuple, None, bool, int, float, str, torch.Tensor or numpy.ndarray)")


def _encode_key(key: Any, path: str) -> Any:
    if key is not None and not isinstance(key, (bool, int, float, str)):
        raise TypeError(f"cannot checkpoint {path or 'state'}: dict key {key!r} of type {type(key).__name__} "
                        "(expected str, int, float, bool or None)")
    return _encode(key, path, {}, set())


def _add_tensor(t: Tensor, path: str, tensors: dict[str, Tensor], storages: set[int]) -> str:
    """Register t under a unique name derived from its path; clone it where safetensors would refuse it."""
    storage = t.untyped_storage().data_ptr()
    if not t.is_contiguous() or (storage in storages and t.numel() > 0):
        t = t.clone(memory_format=torch.contiguous_format)
        storage = t.untyped_storage().data_ptr()
    storages.add(storage)
    name, i = path or "/", 1
    while name in tensors:
        name, i = f"{path}#{i}", i + 1
    tensors[name] = t
    return name


def _decode(node: Any, tensors: dict[str, Tensor]) -> Any:
    if isinstance(node, list):
        return [_decode(v, tensors) for v in node]
    if not isinstance(node, dict):
        return node
    if len(node) == 1:
        ((tag, value),) = node.items()
        if tag.startswith(_TAG):
            return _decode_tagged(tag, value, tensors)
    return {k: _decode(v, tensors) for k, v in node.items()}


def _decode_tagged(tag: str, value: Any, tensors: dict[str, Tensor]) -> Any:
    if tag in ("$tensor", "$ndarray"):
        if value not in tensors:
            raise ValueError(f"the skeleton references tensor {value!r}, which is not among the saved tensors")
        return tensors[value] if tag == "$tensor" else tensors[value].numpy()
    if tag == "$tuple":
        return tuple(_decode(v, tensors) for v in value)
    if tag == "$float":
        return float(value)
    if tag == "$dict":
        return {_decode(k, tensors): _decode(v, tensors) for k, v in value}
    raise ValueError(f"unknown tag {tag!r} in the skeleton (expected $tensor, $ndarray, $tuple, $float or $dict)")


# ---- checkpoint folders ---------------------------------------------------------------------------------------------
def save_checkpoint(run_dir: Path, step: int, state: dict, keep: int = 2, extra=None) -> Path:
    """Write `state` as checkpoint `step` of run_dir, crash-safely, point latest.json (and `last`) to it and keep
    the newest `keep` checkpoints. `extra(folder)` writes more files into the checkpoint before it is renamed
    into place (the policy's pretrained_model/). Returns the checkpoint folder.

    Step folders after `step` are removed: they belong to a timeline the run abandoned when it resumed from an
    earlier checkpoint (a crash between a folder's rename and latest.json's update), and re-saving a step
    replaces it.
    """
    if keep < 1:
        raise ValueError(f"keep must be >= 1, got {keep}")
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    tensors, meta = flatten_state(state)  # first: an unsupported value fails before anything is written
    final = root / f"step_{step:09d}"
    tmp = _leftover_name(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    save_file(tensors, str(tmp / TENSORS_FILE))
    _fsync(tmp / TENSORS_FILE)
    _write_json(tmp / META_FILE, {"format": FORMAT, "step": step, "state": meta})
    if extra is not None:
        extra(tmp)
    _fsync(tmp)
    if final.exists():  # a resumed run re-saving a step it saved before its crash: move the old one aside first
        _remove(final)
    os.rename(tmp, final)
    _fsync(root)
    _write_json_atomic(root / LATEST_FILE, {"format": FORMAT, "step": step, "path": final.name})
    _link_last(root, final.name)
    folders = _step_dirs(root)
    current = folders.index(final)
    for old in folders[current + 1 :] + folders[: max(0, current + 1 - keep)]:  # abandoned, then beyond `keep`
        _remove(old)
    return final


def load_latest_checkpoint(run_dir: Path) -> tuple[int, dict] | None:
    """(step, state) of the newest checkpoint of run_dir, or None when it has none.

    Follows latest.json; where it is missing, corrupt or dangling, falls back to the newest complete step folder
    (every step folder is complete: it appears by an atomic rename). Removes `.tmp-` leftovers of crashed saves.
    Raises CheckpointError when the chosen checkpoint's files cannot be read.
    """
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return None
    for leftover in root.glob(f"*{LEFTOVER_MARK}*"):
        if leftover.is_dir() and not leftover.is_symlink():
            shutil.rmtree(leftover)
        else:
            leftover.unlink()
    folder = _latest_from_pointer(root)
    if folder is None:
        folders = _step_dirs(root)
        if not folders:
            return None
        folder = folders[-1]
    return _read_checkpoint(folder)


def has_checkpoint(run_dir: Path) -> bool:
    """Whether run_dir holds a complete checkpoint (without reading it)."""
    root = Path(run_dir) / "checkpoints"
    return root.is_dir() and bool(_step_dirs(root))


def _latest_from_pointer(root: Path) -> Path | None:
    """The folder latest.json names, or None if latest.json is missing, unreadable or names no step folder."""
    try:
        name = json.loads((root / LATEST_FILE).read_text())["path"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not isinstance(name, str) or not STEP_DIR.match(name) or not (root / name).is_dir():
        return None
    return root / name


def _read_checkpoint(folder: Path) -> tuple[int, dict]:
    meta_path, tensors_path = folder / META_FILE, folder / TENSORS_FILE
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"cannot read {meta_path}: {e}; expected the JSON written by save_checkpoint") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or not isinstance(meta.get("step"), int):
        raise CheckpointError(f"{meta_path} is not a training checkpoint: expected an object with format "
                              f"{FORMAT!r}, an int 'step' and a 'state'")
    try:
        tensors = load_file(str(tensors_path), device="cpu")
    except Exception as e:  # safetensors raises its own error type for a malformed file, OSError for a missing one
        raise CheckpointError(f"cannot read {tensors_path}: {e}; expected the safetensors file written by "
                              "save_checkpoint") from e
    try:
        state = unflatten_state(tensors, meta["state"])
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{meta_path} does not match {tensors_path}: {e}") from e
    return meta["step"], state


def _link_last(root: Path, name: str) -> None:
    """checkpoints/last -> the newest step folder (a relative symlink, replaced atomically), as LeRobot's; where
    the file system has no symlinks latest.json alone names it."""
    tmp = root / f"{LAST_LINK}{LEFTOVER_MARK}{os.getpid()}"
    try:
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        os.symlink(name, tmp, target_is_directory=True)
        os.replace(tmp, root / LAST_LINK)
    except OSError:
        tmp.unlink(missing_ok=True)


def read_run_config(run_dir: Path) -> dict:
    """A finetune run folder's run_config.json (how the run was configured), or a one-line CheckpointError."""
    path = Path(run_dir) / "run_config.json"
    try:
        config = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise CheckpointError(f"cannot read {path} ({err}); expected the run_config.json a finetune writes") from err
    if not isinstance(config, dict):
        raise CheckpointError(f"{path} holds a {type(config).__name__}, not the mapping of fields a finetune writes")
    return config


def resolve_checkpoint(path: Path) -> Path:
    """A checkpoint folder from its path, `checkpoints/last`, or a run folder (its newest checkpoint)."""
    path = Path(path)
    if (path / META_FILE).is_file():
        return path.resolve()
    root = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    folder = _latest_from_pointer(root) if root.is_dir() else None
    if folder is None and root.is_dir() and (folders := _step_dirs(root)):
        folder = folders[-1]
    if folder is None:
        raise CheckpointError(f"{path} is neither a training checkpoint (a folder with {META_FILE}) nor a run folder "
                              "with checkpoints/; expected e.g. <run>/checkpoints/last or <run>/checkpoints/step_<n>")
    return folder.resolve()


def read_checkpoint(path: Path) -> tuple[int, dict]:
    """(step, state) of the checkpoint at `path` (see resolve_checkpoint)."""
    return _read_checkpoint(resolve_checkpoint(path))


def _step_dirs(root: Path) -> list[Path]:
    """Complete checkpoint folders of root, oldest first."""
    dirs = [p for p in root.iterdir() if STEP_DIR.match(p.name) and p.is_dir()]
    return sorted(dirs, key=lambda p: int(STEP_DIR.match(p.name).group(1)))


def _leftover_name(path: Path, suffix: str = "") -> Path:
    return path.with_name(f"{path.name}{LEFTOVER_MARK}{os.getpid()}{suffix}")


def _remove(folder: Path) -> None:
    """Rename the folder to a leftover first (atomic), so a crash mid-delete never leaves a partial step folder."""
    doomed = _leftover_name(folder, "-removed")
    os.rename(folder, doomed)
    shutil.rmtree(doomed)


def _write_json(path: Path, obj: Any) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, allow_nan=False)
        f.flush()
        os.fsync(f.fileno())


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = _leftover_name(path)
    _write_json(tmp, obj)
    os.replace(tmp, path)
    _fsync(path.parent)


def _fsync(path: Path) -> None:
    """Flush a file's or a folder's entries to disk (a folder's fsync makes renames inside it durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# ---- what a trainer saves -------------------------------------------------------------------------------------------
def agent_state(agent: nn.Module) -> dict:
    """The agent's state_dict and every optimizer's: the agents keep their optimizers as plain attributes, outside
    state_dict, and Adam's moments and step counts are needed for training to continue bitwise."""
    return {"module": agent.state_dict(), "optimizers": {k: o.state_dict() for k, o in _optimizers(agent).items()}}


def load_agent_state(agent: nn.Module, state: dict) -> None:
    """Restore `agent_state` into an agent built with the same config (strict: every key must match)."""
    optimizers = _optimizers(agent)
    if set(optimizers) != set(state["optimizers"]):
        raise CheckpointError(f"the checkpoint has optimizers {sorted(state['optimizers'])}, the agent "
                              f"{sorted(optimizers)}: expected an agent of the same algorithm")
    agent.load_state_dict(state["module"])
    for name, optimizer in optimizers.items():
        optimizer.load_state_dict(state["optimizers"][name])


def _optimizers(agent: nn.Module) -> dict[str, torch.optim.Optimizer]:
    return {k: v for k, v in sorted(vars(agent).items()) if isinstance(v, torch.optim.Optimizer)}


def load_buffer_state(buffer: ReplayBuffer, state: dict[str, Tensor]) -> None:
    """Restore `ReplayBuffer.state_dict()` (the first `size` rows of every field and the write pointer) into a
    buffer of the same capacity and dimensions, so sampling and wrap-around continue where they were."""
    missing = {*buffer.stored_fields, "ptr"} - set(state)
    if missing:
        raise CheckpointError(f"replay buffer state lacks {sorted(missing)}: expected ReplayBuffer.state_dict()")
    size, ptr = state["reward"].shape[0], int(state["ptr"])
    if size > buffer.capacity or not 0 <= ptr < buffer.capacity:
        raise CheckpointError(f"replay buffer state has {size} rows and write pointer {ptr}, the buffer capacity "
                              f"{buffer.capacity}: expected the buffer_capacity of the checkpointed run")
    for key in buffer.stored_fields:
        rows, target = state[key], buffer.data[key]
        if rows.shape != (size, *target.shape[1:]) or rows.dtype != target.dtype:
            raise CheckpointError(f"replay buffer field {key!r} is {tuple(rows.shape)} {rows.dtype}, expected "
                                  f"{(size, *target.shape[1:])} {target.dtype}")
    for key in buffer.stored_fields:
        buffer.data[key][:size] = state[key]
    buffer.size, buffer.ptr = size, ptr


# ---- random number generators ---------------------------------------------------------------------------------------
def rng_state() -> dict:
    """The global RNGs: torch's CPU (and every CUDA device's, where available), numpy's legacy global and python's
    `random`; code that draws without an explicit generator (e.g. torch.randperm) depends on them."""
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(legacy=False), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore `rng_state()`. CUDA states are restored only where CUDA is available (same device count needed)."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def generator_state(generator: torch.Generator) -> Tensor:
    """A torch.Generator's state (a CPU byte tensor), e.g. the trainer's sampling generator or the collector's."""
    return generator.get_state()


def set_generator_state(generator: torch.Generator, state: Tensor) -> None:
    generator.set_state(state)


# ---- a finetune run's learner: everything a resumed run needs ------------------------------------------------------
def learner_state(agent, explorer, buffer, nstep, collector, streams: dict[str, torch.Generator], loop: dict,
                  rows) -> dict:
    """Everything a resumed run needs to continue learning exactly where this one stood (see LoopState). `streams`:
    the run's named random streams (the updates', the collector's, ...), each saved under its name."""
    return {
        "agent": agent_state(agent),
        "explorer": None if explorer is None else {**agent_state(explorer), "memory": explorer.memory.state_dict()},
        "buffer": buffer.state_dict(),
        "nstep_pending": [dict(row) for queue in nstep.pending for row in queue],
        "generators": {name: generator_state(g) for name, g in streams.items()},
        "rng": rng_state(),
        "stats": asdict(collector.stats),
        "loop": dict(loop),
        "metrics_rows": list(rows),
    }


def restore_learner(state, agent, explorer, buffer, collector, streams: dict[str, torch.Generator]) -> dict:
    """Load `learner_state` back. N-step windows that were pending enter the buffer as cut windows (fewer than n
    decisions, bootstrapping from their last next_obs): their episodes do not continue after a resume."""
    from lerobot_dfx.rl.collector import CollectorStats

    load_agent_state(agent, state["agent"])
    if explorer is not None:
        load_agent_state(explorer, state["explorer"])
        explorer.memory.load_state_dict(state["explorer"]["memory"])
    load_buffer_state(buffer, state["buffer"])
    if state["nstep_pending"]:
        pending = state["nstep_pending"]
        buffer.add(**{k: torch.stack([torch.as_tensor(r[k]) for r in pending]) for k in pending[0] if k != "agent"})
    for name, generator in streams.items():  # a stream newer than the checkpoint starts from its seed
        if name in state["generators"]:
            set_generator_state(generator, state["generators"][name])
    set_rng_state(state["rng"])
    collector.stats = CollectorStats(**state["stats"])
    return dict(state["loop"])
