"""`--device=cuda` end to end, checked on a CPU machine: every tensor the learner makes is placed on the configured
device explicitly (lerobot_dfx.devices), never by torch's default device or a device named in the code.

What would fail on a GPU: a tensor the learner makes on the CPU (`torch.zeros(n)`, `torch.randn(..., generator=g)`,
`device="cpu"`) meeting one on the GPU. On a CPU machine both are the CPU, so nothing fails by itself; the checks
below make those mistakes visible anyway:

* `LearnerDeviceGuard` (a TorchFunctionMode) watches every tensor factory (zeros, randn, arange, as_tensor, ...),
  random draw and `Tensor.to` called from the learner's code (lerobot_dfx/agents, rl, exploration, devices.py) while
  whole tiny finetune runs go through it, and records each call that gives no device (it would follow torch's
  default device), names one by a string (a device literal: the learner passes torch.device objects, the base's),
  draws from a generator other than through lerobot_dfx.devices (a CPU generator cannot draw on a GPU) or makes a
  tensor elsewhere than the configured device.
* `test_no_device_literals_in_the_learner` forbids "cpu"/"cuda" strings and .cpu()/.cuda() calls in those packages
  (the allow-list says why each exception moves to the CPU on purpose).
* The meta device stands in for a GPU where no data is needed: agents, buffers, explorers and draws made "on meta"
  must all end up there.
"""

from __future__ import annotations

import ast
import json
import sys
from pathlib import Path

import pytest
import torch
from torch.overrides import TorchFunctionMode

from lerobot_dfx import devices

PACKAGE = Path(devices.__file__).resolve().parent
LEARNER = ("agents", "rl", "exploration")
TORCH_DIR = str(Path(torch.__file__).resolve().parent)
FACTORIES = {torch.zeros, torch.ones, torch.empty, torch.full, torch.arange, torch.linspace, torch.eye, torch.rand,
             torch.randn, torch.randint, torch.randperm, torch.normal, torch.tensor, torch.as_tensor, torch.asarray,
             torch.scalar_tensor, torch.from_numpy}
# Draws that take a generator but make no new tensor from nothing (the guard checks their generator only).
DRAWS = {torch.multinomial, torch.bernoulli, torch.poisson, torch.Tensor.normal_, torch.Tensor.uniform_,
         torch.Tensor.random_, torch.Tensor.bernoulli_, torch.Tensor.exponential_}
# Learner functions that make CPU tensors on purpose (the runtime guard skips them).
EXEMPT = {
    ("rl/offline.py", "demo_decision_rows"): "index arithmetic over the demo dataset's frames, once, on the CPU; "
                                             "ReplayBuffer.add moves the rows to the learner's device",
    ("rl/checkpoint.py", "_encode"): "a checkpoint is saved from CPU tensors",
    # Modules are initialized on the CPU (from the CPU RNG: a GPU run starts from the weights of a CPU run of the same
    # seed) and moved before their optimizers are made; test_agents_buffers_and_explorers_are_made_on_the_asked_device
    # checks that they land on the device.
    **{(f, "__init__"): "a module's initialization" for f in ("agents/networks.py", "agents/dsrl.py", "agents/resfit.py",
                                                              "exploration/e3b.py")},
    ("agents/networks.py", "mlp"): "a module's initialization (the plain MLP factory the modules' __init__ call)",
}


def _learner_frame():
    """The first frame outside torch that called the intercepted function, if it is the learner's (else None)."""
    frame = sys._getframe(2)
    while frame is not None and frame.f_code.co_filename.startswith(TORCH_DIR):
        if "/optim/" in frame.f_code.co_filename:  # an optimizer's own state (Adam's CPU step count), torch's choice
            return None
        frame = frame.f_back
    if frame is None:
        return None
    path = Path(frame.f_code.co_filename).resolve()
    if path.parent.name not in LEARNER and path.name != "devices.py" or PACKAGE not in path.parents:
        return None
    where = (path.relative_to(PACKAGE).as_posix(), frame.f_code.co_name)
    return None if where in EXEMPT else f"{where[0]}:{frame.f_lineno} ({where[1]})"


class LearnerDeviceGuard(TorchFunctionMode):
    """Records the learner's tensor factories and .to() calls that do not place their tensor on `expected`
    explicitly, as `violations` ('file:line (function): what')."""

    def __init__(self, expected: torch.device | str):
        super().__init__()
        self.expected = torch.device(expected)
        self.violations: list[str] = []

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if func in FACTORIES or func in DRAWS or func is torch.Tensor.to:
            where = _learner_frame()
            problem = self._problem(func, args, kwargs, out, where) if where is not None else None
            if problem is not None:
                self.violations.append(f"{where}: {problem}")
        return out

    def _problem(self, func, args, kwargs, out, where: str) -> str | None:
        name = getattr(func, "__name__", str(func))
        if func is torch.Tensor.to:
            named = [a for a in (*args[1:], kwargs.get("device")) if isinstance(a, str)]
            return f".to({named[0]!r}): a device named by a string" if named else None
        if kwargs.get("generator") is not None and not where.startswith("devices.py"):
            # torch.randn(..., generator=cpu_generator, device=x.device) passes here and raises on a GPU.
            return f"torch.{name}(generator=...): a CPU generator cannot draw on the GPU, use lerobot_dfx.devices"
        if func not in FACTORIES:
            return None
        device = kwargs.get("device")
        if isinstance(device, str):
            return f"torch.{name}(device={device!r}): a device named by a string, not the configured one"
        copies_tensor = name in ("as_tensor", "asarray", "tensor") and args and isinstance(args[0], torch.Tensor)
        if device is None and not copies_tensor:
            return f"torch.{name} without device=: placed by torch's default device"
        if isinstance(out, torch.Tensor) and out.device != self.expected:
            return f"torch.{name} made a tensor on {out.device}, the run's device is {self.expected}"
        return None


def run_guarded(args: list[str]) -> None:
    """A whole finetune run (`lerobot-dfx finetune` args) under the guard, which must see no violation."""
    from lerobot_dfx.cli import main

    with LearnerDeviceGuard("cpu") as guard:
        assert main(args) == 0
    found = sorted(set(guard.violations))
    assert not found, "learner tensors not placed on the run's device:\n" + "\n".join(found)


# ---- the guard itself ---------------------------------------------------------------------------------------------
def test_the_guard_sees_default_device_and_literal_device_tensors_made_by_the_learner(monkeypatch):
    """The guard is not vacuous: a learner function making `torch.zeros(n)`, `device="cpu"` or drawing from a
    generator directly is reported (with its line), the same call from a test is not, an explicit device is fine."""
    from lerobot_dfx.rl import buffer as buffer_module

    code = compile("def bad(n, device):\n    torch.zeros(n)\n    torch.ones(n, device='cpu')\n"
                   "    torch.zeros(n).to('cpu')\n    torch.zeros(n, device=device)\n"
                   "    torch.randn(n, generator=torch.Generator(), device=device)\n",
                   buffer_module.__file__, "exec")
    namespace = {"torch": torch}
    exec(code, namespace)  # a function whose frames are the buffer module's
    with LearnerDeviceGuard("cpu") as guard:
        namespace["bad"](3, torch.device("cpu"))
        torch.zeros(3)  # the test's own call: not the learner's
    assert [v.split(": ", 1)[0] for v in guard.violations] == [
        "rl/buffer.py:2 (bad)", "rl/buffer.py:3 (bad)", "rl/buffer.py:4 (bad)", "rl/buffer.py:4 (bad)",
        "rl/buffer.py:6 (bad)"]
    assert "default device" in guard.violations[0] and "string" in guard.violations[1]
    assert "generator" in guard.violations[4]


# ---- whole runs under the guard -------------------------------------------------------------------------------------
@pytest.mark.parametrize("preset,extra", [
    ("dfexpense_sample", ["--algorithm.target_heads=2", "--algorithm.distill_source=stored",
                          "--algorithm.pairs_per_row=2", "--checkpoint_every=40"]),
    # The explorers' runs are slow under the guard (every torch call inspected): kept out of the 4-minute default run.
    pytest.param("e3b_state", ["--explorer.batch_size=8", "--explorer.hidden=16"], marks=pytest.mark.slow),
    pytest.param("plan2explore", ["--algorithm.update_path=per_step", "--explorer.batch_size=8",
                                  "--explorer.hidden=16"], marks=pytest.mark.slow),
])
def test_dsrl_learner_places_every_tensor_on_the_run_device(preset, extra, tiny_base_dir, tmp_path):
    """DSRL-NA's whole learner: the collector's decisions (candidates, scoring, fleet normalization, sampled
    selection, rows), the buffer, train_round / the per-step update with REDQ heads and stored pairs, the explorers'
    models and memories, evaluation in both modes, checkpoints and the saved policy."""
    from conftest import SHORT_EPISODES, tiny_args

    args = tiny_args(tiny_base_dir, tmp_path / "run", preset=preset, steps=80) + [
        "--eval_every=80", "--eval_modes=[stochastic,deterministic]", SHORT_EPISODES, *extra]
    run_guarded(args)
    last = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    trained = {"e3b_state": "e3b_dynamics_loss", "plan2explore": "p2e_dynamics_loss"}.get(preset, "q_noise_loss")
    assert last["updates"] > 0 and trained in last  # the guarded path included the updates


def test_resfit_learner_places_every_tensor_on_the_run_device(tiny_base_dir, demo_dataset, tmp_path):
    """ResFiT's whole learner: residual candidates, n-step rows, online + demo batches, critic and actor updates."""
    from test_resfit import resfit_args

    args = resfit_args(tiny_base_dir, demo_dataset, tmp_path / "run", "dfexpense", steps=64,
                       extra=["--algorithm.critic_warmup_steps=0", "--algorithm.actor_delay=1",
                              "--eval_modes=[deterministic,stochastic]"])
    run_guarded(args)


# ---- the device argument is honoured (meta stands in for a GPU) -------------------------------------------------
def test_draws_are_made_on_the_generator_and_land_on_the_target_device():
    """CPU runs draw bit for bit as plain torch calls; another device gets the same numbers, moved."""
    draws = {
        "randn": (lambda g, d: devices.randn((3, 4), g, d), lambda g: torch.randn((3, 4), generator=g)),
        "randint": (lambda g, d: devices.randint(7, (5,), g, d), lambda g: torch.randint(7, (5,), generator=g)),
        "randperm": (lambda g, d: devices.randperm(6, g, d), lambda g: torch.randperm(6, generator=g)),
    }
    probs = torch.tensor([[0.2, 0.3, 0.5], [0.6, 0.3, 0.1]])
    assert torch.equal(devices.multinomial(probs, 2, torch.Generator().manual_seed(1)),
                       torch.multinomial(probs, 2, generator=torch.Generator().manual_seed(1)))
    for name, (ours, plain) in draws.items():
        assert torch.equal(ours(torch.Generator().manual_seed(1), torch.device("cpu")),
                           plain(torch.Generator().manual_seed(1))), name
        gen = torch.Generator().manual_seed(1)
        assert ours(gen, torch.device("meta")).device.type == "meta", name
        assert not torch.equal(gen.get_state(), torch.Generator().manual_seed(1).get_state()), name  # it drew
    assert devices.randn((2,), None, torch.device("meta")).device.type == "meta"  # no generator: the device's RNG


def test_agents_buffers_and_explorers_are_made_on_the_asked_device():
    from lerobot_dfx.agents.config import make_agent
    from lerobot_dfx.agents.dsrl import DSRLConfig
    from lerobot_dfx.agents.resfit import ResFiTConfig
    from lerobot_dfx.exploration.explorers import ExplorerConfig, make_explorer
    from lerobot_dfx.rl.buffer import ReplayBuffer

    meta = torch.device("meta")
    dims = {"obs_dim": 6, "noise_shape": [4, 2], "chunk_dim": 4}
    for cfg in (DSRLConfig(hidden=8, layers=1, ensemble_size=2), ResFiTConfig(hidden=8, layers=1, ensemble_size=2)):
        agent = make_agent(cfg, dims, device=meta)
        assert agent.device == meta
        assert {t.device for t in (*agent.parameters(), *agent.buffers())} == {meta}
        params = {id(p) for p in agent.parameters()}
        optimizers = [o for o in vars(agent).values() if isinstance(o, torch.optim.Optimizer)]
        assert optimizers and all(id(p) in params for o in optimizers for g in o.param_groups for p in g["params"])
    buffer = ReplayBuffer(5, 6, 8, 4, distill_pairs=2, device="meta")
    assert {v.device for v in buffer.data.values()} == {meta}
    for interest in ("e3b", "plan2explore"):
        explorer = make_explorer(interest, ExplorerConfig(hidden=8), dims, 2, device=meta)
        assert {t.device for t in (*explorer.parameters(), *explorer.buffers())} == {meta}
        assert explorer.memory.device == meta


def test_a_buffer_saves_cpu_tensors_and_loads_them_onto_its_device():
    from lerobot_dfx.rl.buffer import ReplayBuffer
    from lerobot_dfx.rl.checkpoint import load_buffer_state

    buffer = ReplayBuffer(4, 2, 2, 2)
    buffer.add(obs=torch.ones(3, 2), noise=torch.ones(3, 2), chunk=torch.ones(3, 2), reward=torch.ones(3),
               next_obs=torch.ones(3, 2), terminal=torch.zeros(3, dtype=torch.bool),
               truncated=torch.zeros(3, dtype=torch.bool), executed=torch.ones(3), nsteps=torch.ones(3))
    state = buffer.state_dict()
    assert {v.device.type for v in state.values()} == {"cpu"}
    state["obs"][0, 0] = 7.0  # a copy, not a view of the rows
    assert buffer.data["obs"][0, 0] == 1.0
    on_meta = ReplayBuffer(4, 2, 2, 2, device="meta")
    load_buffer_state(on_meta, state)
    assert on_meta.size == 3 and on_meta.data["obs"].device.type == "meta"


# ---- no device literals in the learner ------------------------------------------------------------------------------
# (file, a snippet of the line) -> why that line names a device or moves to the CPU on purpose.
ALLOWED = {
    ("rl/collector.py", ".cpu().numpy()"): "the chosen chunks go to the envs as numpy actions",
    ("rl/rollout.py", ".cpu().numpy()"): "the base's chunks go to the envs as numpy actions",
    ("rl/checkpoint.py", 'load_file(str(tensors_path), device="cpu")'): "checkpoints load onto the CPU (map_location): "
                                                                        "load_state_dict and load_buffer_state copy "
                                                                        "them onto the learner's device",
    ("rl/checkpoint.py", "obj.detach().cpu()"): "a checkpoint is saved from CPU tensors",
    ("rl/checkpoint.py", 'state["cuda"]'): "the key of the CUDA RNG states in rng_state(), not a device",
    ("rl/checkpoint.py", '"cuda" in state'): "the same key",
    ("rl/distributed.py", 'torch.device("cpu")'): "the gloo context's default device (nccl takes the rank's GPU)",
    ("rl/distributed.py", 'device: str | torch.device = "cpu"'): "the same default for DistributedContext.create",
    ("rl/distributed.py", 'device.type != "cuda"'): "nccl needs a CUDA device: a check, no tensor",
    ("rl/distributed.py", 'torch.device("cuda", local_rank)'): "nccl: one GPU per local rank",
    ("rl/distributed.py", '"nccl" if device.type == "cuda"'): "the backend follows the device: a check, no tensor",
}


def device_literals(root: Path):
    """(file, line number, line) of every 'cpu'/'cuda'/'mps' string and .cpu()/.cuda() call under the learner's
    packages."""
    for sub in LEARNER:
        for path in sorted((root / sub).rglob("*.py")):
            lines = path.read_text().splitlines()
            for node in ast.walk(ast.parse(path.read_text())):
                literal = isinstance(node, ast.Constant) and isinstance(node.value, str) and (
                    node.value.split(":")[0] in ("cpu", "cuda", "mps"))
                call = isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and (
                    node.func.attr in ("cpu", "cuda"))
                if literal or call:
                    yield path.relative_to(root).as_posix(), node.lineno, lines[node.lineno - 1].strip()


def test_no_device_literals_in_the_learner():
    """The learner takes its device from the base (`--device`): a 'cpu'/'cuda' string or a .cpu()/.cuda() call in
    lerobot_dfx/agents, rl or exploration is a tensor on a fixed device, which a GPU run would trip over (saved
    state goes to lerobot_dfx.devices.CPU). Exceptions are allowed line by line, with their reason."""
    found = [(f, n, line) for f, n, line in device_literals(PACKAGE)
             if not any(f == file and snippet in line for file, snippet in ALLOWED)]
    assert not found, "device literals in the learner (use the base's device, or devices.CPU for saved state):\n" + \
        "\n".join(f"{f}:{n}: {line}" for f, n, line in found)


def test_the_literal_check_sees_literals(tmp_path):
    (tmp_path / "rl").mkdir(parents=True)
    (tmp_path / "rl" / "m.py").write_text("import torch\nx = torch.zeros(2, device='cuda:0')\ny = x.cpu()\nz = 'cpus'\n")
    assert sorted((f, n) for f, n, _ in device_literals(tmp_path)) == [("rl/m.py", 2), ("rl/m.py", 3)]
