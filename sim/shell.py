"""What the simulator's command lines share (python -m sim.emulator, its desk): an event that
SIGINT and SIGTERM set, so serving ends cleanly, and a symlink to the pty while serving."""
from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager

__all__ = ["stop_on_signal", "linked", "link_problem", "LinkError"]


class LinkError(Exception):
    """The --link symlink could not be made (one line naming it)."""


def stop_on_signal() -> threading.Event:
    """An event that SIGINT and SIGTERM set from now on (call it before printing the device, so a
    quick SIGTERM still ends cleanly)."""
    done = threading.Event()

    def _on_signal(signum, frame):
        done.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    return done


def link_problem(link: str | None) -> str | None:
    """Why ``--link`` cannot be made (one line naming it), checked before the device is served; None
    when it can (its folder exists and nothing but an old symlink is there). A bad one ended
    python -m sim.emulator in a traceback, after it had printed the device."""
    if link is None:
        return None
    if not link.strip():
        return "--link: needs a path, got an empty one"
    if os.path.lexists(link) and not os.path.islink(link):
        return f"--link {link}: {'a folder' if os.path.isdir(link) else 'a file'} is there (only an old symlink is replaced)"
    folder = os.path.dirname(os.path.abspath(link))
    if not os.path.isdir(folder):
        return f"--link {link}: no folder {folder}"
    if not os.access(folder, os.W_OK):
        return f"--link {link}: cannot write in {folder}"
    return None


@contextmanager
def linked(link: str | None, path: str):
    """``link`` a symlink to ``path`` while the block runs (an old symlink there is replaced);
    LinkError where it cannot be made."""
    if link is None:
        yield
        return
    try:
        if os.path.islink(link):
            os.unlink(link)
        os.symlink(path, link)
    except OSError as exc:
        raise LinkError(f"--link {link}: cannot make it ({exc.strerror})") from None
    try:
        yield
    finally:
        if os.path.islink(link) and os.readlink(link) == path:
            os.unlink(link)
