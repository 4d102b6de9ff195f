"""The failures of bring-up (controller.bringup): refusals before anything is written, and faults
part way, each naming the joint, the servo and what to do next."""
from __future__ import annotations

__all__ = ["BringupError", "BringupRefused", "BringupFault"]


class BringupError(Exception):
    """Bring-up could not go on; the message names joint, servo and the way forward."""


class BringupRefused(BringupError, ValueError):
    """Refused before writing anything: the bus or a servo is not as the step needs (another
    model than the config's, servos sharing an id, more than one candidate, an id taken)."""


class BringupFault(BringupError, RuntimeError):
    """A step failed part way (a write that does not read back, a servo that stopped answering,
    no servo to set up); ``done`` lists what had been written and verified before, ``unconfirmed``
    what was sent but not confirmed (the bus failed before its read-back: the servo may hold it)."""

    def __init__(self, message: str, done: tuple[str, ...] = (), unconfirmed: tuple[str, ...] = ()) -> None:
        self.done = tuple(done)
        self.unconfirmed = tuple(unconfirmed)
        if unconfirmed:
            message = f"{message} (sent but not confirmed, so the servo may hold it: {', '.join(unconfirmed)})"
        if done:
            message = f"{message} (written and verified before: {', '.join(done)})"
        super().__init__(message)
