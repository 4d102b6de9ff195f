"""Fixtures for the simulator's tests: the real dynamixel-sdk's port, patient on a busy machine."""
from __future__ import annotations

from contextlib import contextmanager

import pytest
from dynamixel_sdk import PortHandler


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
