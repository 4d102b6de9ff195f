"""Shared test fixtures.

Tests that need the real attitude logs in ../shared/data use `shared_logs`; when the folder is
missing they skip on a developer's machine but fail in CI (CI=true), so a broken checkout can
never pass by skipping. `sdk_port` opens an emulator's pty with the real dynamixel-sdk, patient
with a busy machine.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import pytest
from dynamixel_sdk import PortHandler
from hypothesis import settings

# No test may fail for being slow (the machines are shared and noisy): hypothesis's per-example
# deadline is a timed assertion, so it is off for every property test.
settings.register_profile("gimbal", deadline=None)
settings.load_profile("gimbal")

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_LOGS = (PROJECT_ROOT.parent / "shared" / "data" / "logs").resolve()  # as `validate` names its cases (../shared may be a link)


def _require_shared_logs() -> Path:
    if SHARED_LOGS.is_dir():
        return SHARED_LOGS
    message = f"real attitude logs not found at {SHARED_LOGS} (expected ../shared/data/logs beside the project)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture(scope="session")
def shared_logs() -> Path:
    """Folder of real attitude logs (../shared/data/logs)."""
    return _require_shared_logs()


@pytest.fixture(scope="session")
def project_root() -> Path:
    return PROJECT_ROOT


class PatientPortHandler(PortHandler):
    """dynamixel-sdk's PortHandler, waiting ``patience_ms`` for a status packet instead of its
    34 ms: the emulator shares a busy machine's CPU with the test (bytes and SDK code unchanged)."""

    patience_ms = 2000.0

    def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.patience_ms

    @contextmanager
    def briefly(self, ms: float = 50.0):
        """For calls that must get no answer: wait ``ms`` only (the next call flushes a late one)."""
        self.patience_ms = ms
        try:
            yield
        finally:
            self.patience_ms = PatientPortHandler.patience_ms


@pytest.fixture
def sdk_port():
    """The PortHandler class to open emulator ports with: ``port = sdk_port(path)``."""
    return PatientPortHandler
