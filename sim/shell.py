"""What the simulator's command lines share (python -m sim.emulator, its desk): an event that
SIGINT and SIGTERM set, so serving ends cleanly, and a symlink to the pty while serving."""
from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager

__all__ = ["stop_on_signal", "linked"]


def stop_on_signal() -> threading.Event:
    """An event that SIGINT and SIGTERM set from now on (call it before printing the device, so a
    quick SIGTERM still ends cleanly)."""
    done = threading.Event()

    def _on_signal(signum, frame):
        done.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    return done


@contextmanager
def linked(link: str | None, path: str):
    """``link`` a symlink to ``path`` while the block runs (an old symlink there is replaced)."""
    if link is None:
        yield
        return
    if os.path.islink(link):
        os.unlink(link)
    os.symlink(path, link)
    try:
        yield
    finally:
        if os.path.islink(link) and os.readlink(link) == path:
            os.unlink(link)
