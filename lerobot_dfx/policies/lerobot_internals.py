"""The one place lerobot-dfx calls LeRobot internals (not part of its public API), each behind a wrapper that checks
the internal still has the shape we rely on, so a LeRobot that changed it fails here, loudly, naming what changed,
instead of deep inside a finetune. tests/test_lerobot_internals.py runs the checks on the installed LeRobot.

    DiffusionModel._prepare_global_conditioning(batch) -> [B, C]   the frozen base's observation features
    DiffusionModel.conditional_sample(batch_size, global_cond, generator, noise) -> [B, horizon, A]
    DiffusionModel.noise_scheduler, .num_inference_steps            DDIM sampling with a chosen number of steps
"""

from __future__ import annotations

import inspect

from torch import Tensor

from lerobot_dfx.errors import DfxError

# name -> the parameters (after self) we call it with
CALLED = {"_prepare_global_conditioning": ("batch",), "conditional_sample": ("batch_size", "global_cond", "generator",
                                                                           "noise")}
ATTRIBUTES = ("noise_scheduler", "num_inference_steps")


class LeRobotInternalsError(DfxError):
    """The installed LeRobot changed an internal lerobot-dfx relies on."""


def check_diffusion_model(model_class) -> None:
    """LeRobotInternalsError unless `model_class` (LeRobot's DiffusionModel or a subclass) has the methods we call,
    with the parameters we pass."""
    import lerobot

    for name, params in CALLED.items():
        method = getattr(model_class, name, None)
        if method is None:
            raise LeRobotInternalsError(f"lerobot {lerobot.__version__}: {model_class.__name__}.{name} is gone; "
                                        "lerobot-dfx 0.1 was written against lerobot 0.6.1 (pip install lerobot==0.6.1)")
        got = tuple(inspect.signature(method).parameters)[1:]
        if got[: len(params)] != params:
            raise LeRobotInternalsError(f"lerobot {lerobot.__version__}: {model_class.__name__}.{name} takes {got}, "
                                        f"lerobot-dfx passes {params} (written against lerobot 0.6.1)")


def check_model(model) -> None:
    """check_diffusion_model on an instance, plus the attributes whose values we set."""
    check_diffusion_model(type(model))
    missing = [a for a in ATTRIBUTES if not hasattr(model, a)]
    if missing:
        raise LeRobotInternalsError(f"{type(model).__name__} has no {', '.join(missing)}: the installed lerobot "
                                    "changed its diffusion model (lerobot-dfx was written against lerobot 0.6.1)")


def global_conditioning(model, batch: dict[str, Tensor]) -> Tensor:
    """The U-Net's global conditioning [B, C] of a normalized observation history (LeRobot's
    DiffusionModel._prepare_global_conditioning)."""
    return model._prepare_global_conditioning(batch)


def conditional_sample(model, batch_size: int, global_cond: Tensor, noise: Tensor, unet=None) -> Tensor:
    """The denoised trajectory [B, horizon, A] from an initial noise (LeRobot's DiffusionModel.conditional_sample).
    `unet`: a stand-in for model.unet during this call only (the frozen base's TracedUNet)."""
    if unet is None:
        return model.conditional_sample(batch_size, global_cond=global_cond, noise=noise)
    eager = model.unet
    model.unet = unet
    try:
        return model.conditional_sample(batch_size, global_cond=global_cond, noise=noise)
    finally:
        model.unet = eager
