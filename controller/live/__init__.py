"""Live control (DESIGN.md "Live control"): a rig that takes targets while it moves, from Python
(RigController), JSON lines over TCP and MAVLink Gimbal Protocol v2. The package's public names;
the work is in its modules."""
from controller.live.controller import RigController, RigFault
from controller.live.status import Status, Subscription

__all__ = ["RigController", "RigFault", "Status", "Subscription"]
