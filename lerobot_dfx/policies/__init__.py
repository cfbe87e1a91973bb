"""Policies that lerobot-dfx adds to LeRobot, one folder each in LeRobot's layout."""

from lerobot_dfx.draccus_help import memoize_draccus_help

memoize_draccus_help()  # every module here loads LeRobot policy configs, each through a draccus parser
