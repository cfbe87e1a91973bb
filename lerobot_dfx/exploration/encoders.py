"""Frozen image encoders for E3B (the paper's E3B-DINO), pluggable because pretrained weights cannot be downloaded
here: any local encoder works.

    --explorer.encoder=torchvision:resnet18 --explorer.encoder_weights=resnet18.safetensors
    --explorer.encoder=my_package.encoders:dino_vits16      (a callable returning an nn.Module)

The encoder sees the env's image observation (LeRobot layout: float [3, H, W] in [0, 1]), resized to
`image_size` and normalized with ImageNet's mean and std (what DINO and torchvision models were trained on), and
returns one feature vector per image. Its weights never change.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from lerobot_dfx.devices import CPU
from lerobot_dfx.errors import ConfigError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
IMAGE_PREFIX = "observation.images."
# Classification heads stripped from torchvision models, so that they return their penultimate features.
_HEADS = ("fc", "head", "heads", "classifier")


class FrozenImageEncoder:
    """raw observations {key: [B, 3, H, W]} -> features [B, D] of a frozen module."""

    def __init__(self, module: nn.Module, image_key: str, image_size: int, device: torch.device | str = CPU):
        self.device = torch.device(device)
        self.module = module.eval().requires_grad_(False).to(self.device)
        self.image_key, self.image_size = image_key, image_size
        self.mean = torch.tensor(IMAGENET_MEAN, device=self.device).view(1, 3, 1, 1)
        self.std = torch.tensor(IMAGENET_STD, device=self.device).view(1, 3, 1, 1)

    @torch.no_grad()
    def __call__(self, raw_obs: dict) -> Tensor:
        images = torch.as_tensor(np.asarray(raw_obs[self.image_key]), dtype=torch.float32, device=self.device)
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"{self.image_key}: expected images [B, 3, H, W] in [0, 1], got {tuple(images.shape)}")
        images = torch.nn.functional.interpolate(images, size=(self.image_size, self.image_size), mode="bilinear",
                                                 align_corners=False, antialias=True)
        return self.module((images - self.mean) / self.std).flatten(1)


def load_module(spec: str, weights: str = "") -> nn.Module:
    """The nn.Module named by `spec` ('torchvision:<arch>' with local safetensors weights, or 'module:callable')."""
    if spec.startswith("torchvision:"):
        import torchvision
        from safetensors.torch import load_file

        arch = spec.split(":", 1)[1]
        if not weights:
            raise ConfigError(f"explorer.encoder={spec} needs explorer.encoder_weights=<a local .safetensors file> "
                              "(nothing is downloaded)")
        if not Path(weights).is_file():
            raise ConfigError(f"explorer.encoder_weights: no such file {weights}")
        try:
            model = torchvision.models.get_model(arch, weights=None)
        except ValueError as err:
            raise ConfigError(f"explorer.encoder: torchvision has no model {arch!r} ({err})") from err
        try:
            model.load_state_dict(load_file(weights))
        except RuntimeError as err:
            raise ConfigError(f"explorer.encoder_weights {weights} do not fit torchvision's {arch}: {err}") from err
        for name in _HEADS:
            if isinstance(getattr(model, name, None), nn.Module):
                setattr(model, name, nn.Identity())
        return model
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ConfigError(f"explorer.encoder must be 'state', 'torchvision:<arch>' or 'package.module:factory', "
                          f"got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"explorer.encoder={spec}: cannot import {attr!r} from {module_name!r} ({err})") from err
    module = factory()
    if not isinstance(module, nn.Module):
        raise ConfigError(f"explorer.encoder={spec} returned {type(module).__name__}, expected a torch nn.Module")
    return module


def make_encoder(cfg, observation_space, device: torch.device | str = CPU) -> FrozenImageEncoder | None:
    """None for E3B-State (phi is learned inside E3B), else the frozen image encoder of cfg.encoder on `device`."""
    if cfg.encoder == "state":
        return None
    keys = [k for k in (observation_space.spaces if observation_space is not None else {}) if k.startswith(IMAGE_PREFIX)]
    image_key = cfg.image_key or (keys[0] if keys else "")
    if image_key not in keys:
        raise ConfigError(f"E3B with a frozen image encoder needs the image observation {image_key or '<any>'!r}; "
                          f"the env gives {keys or 'no images'}: add cameras, e.g. --env_kwargs='{{\"cameras\": "
                          "[\"top\"]}' (two_route) or '{\"cameras\": [\"agentview\"]}' (robosuite)")
    encoder = FrozenImageEncoder(load_module(cfg.encoder, cfg.encoder_weights), image_key, cfg.image_size, device)
    probe = np.zeros((1, *observation_space[image_key].shape), dtype=np.float32)
    encoder.dim = encoder({image_key: probe}).shape[-1]  # the embedding size E3B's dynamics model predicts
    return encoder
