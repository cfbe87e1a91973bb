"""Torch threads: one thread collects, `learner_threads` learn (lerobot_dfx.utils, the trainer's train)."""

from __future__ import annotations

import os

import pytest
import torch
from conftest import SHORT_EPISODES, tiny_args

from lerobot_dfx.commands.finetune import FinetuneConfig
from lerobot_dfx.utils import learner_threads, torch_threads
from lerobot_dfx.validation import FieldError


def test_learner_threads_are_the_request_else_omp_num_threads_else_two_cores_at_most(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert learner_threads(3) == 3 and learner_threads(0) == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # what lerobot-dfx sweep and torchrun give parallel runs
    assert learner_threads(0) == 1 and learner_threads(4) == 4
    monkeypatch.setenv("OMP_NUM_THREADS", "")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert learner_threads(0) == 1


def test_torch_threads_restores_the_count_even_after_an_error():
    before = torch.get_num_threads()
    with torch_threads(before + 1):
        assert torch.get_num_threads() == before + 1
    with pytest.raises(ValueError), torch_threads(before + 2):
        raise ValueError
    assert torch.get_num_threads() == before


def test_learner_threads_is_validated():
    with pytest.raises(FieldError, match="learner_threads"):
        FinetuneConfig(learner_threads=-1)


def test_the_updates_run_on_learner_threads_and_the_collection_on_torch_threads(tiny_base_dir, tmp_path, monkeypatch):
    from lerobot_dfx.agents.dsrl import DSRLNAAgent
    from lerobot_dfx.cli import main
    from lerobot_dfx.rl.collector import FleetCollector

    seen = {"update": set(), "collect": set()}
    train_round, step = DSRLNAAgent.train_round, FleetCollector.step

    def recording_round(self, *args, **kwargs):
        seen["update"].add(torch.get_num_threads())
        return train_round(self, *args, **kwargs)

    def recording_step(self):
        seen["collect"].add(torch.get_num_threads())
        return step(self)

    monkeypatch.setattr(DSRLNAAgent, "train_round", recording_round)
    monkeypatch.setattr(FleetCollector, "step", recording_step)
    before = torch.get_num_threads()
    try:
        assert main(tiny_args(tiny_base_dir, tmp_path / "run", steps=64) + ["--learner_threads=3", SHORT_EPISODES]) == 0
    finally:
        torch.set_num_threads(before)  # finetune sets torch_threads for the process
    assert seen == {"update": {3}, "collect": {1}}
