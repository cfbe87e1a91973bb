"""lerobot-dfx: sample-efficient online RL finetuning of pretrained LeRobot diffusion policies."""

__version__ = "0.1.0"
