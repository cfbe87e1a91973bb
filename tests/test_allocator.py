"""keep_freed_memory raises glibc's thresholds where glibc is the C library, and leaves them on request."""

from __future__ import annotations

import platform

from lerobot_dfx.allocator import ENV_SWITCH, keep_freed_memory


def test_keep_freed_memory_sets_glibcs_thresholds_unless_switched_off(monkeypatch):
    monkeypatch.setenv(ENV_SWITCH, "0")
    assert keep_freed_memory() is False
    monkeypatch.delenv(ENV_SWITCH)
    assert keep_freed_memory() is (platform.libc_ver()[0] == "glibc")
