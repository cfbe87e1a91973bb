"""Demonstration datasets: loading LeRobotDatasets for BC and ResFiT, and the locomotion demo maker."""
