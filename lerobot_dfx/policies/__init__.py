"""Policies that lerobot-dfx adds to LeRobot, one folder each in LeRobot's layout."""
