"""The actuator's drive services: the contract between a positioner's I/O (here the simulator) and
its autotune.

Each ``std_srvs/Trigger`` service ``actuator/<name>`` puts one drive source in force, numbered as
``positioner_msgs/ActuatorState.drive_source``: the simulator serves them, the autotune calls them
(its ``DriveRequest`` values are these names), and the virtual-time loop of ``positioner_lab`` maps
requests to sources through the same table.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

from positioner_msgs.msg import ActuatorState

DRIVE_SERVICES: Mapping[str, int] = MappingProxyType(
    {
        'charge': ActuatorState.CHARGE,
        'discharge': ActuatorState.DISCHARGE,
        'hold': ActuatorState.HOLD,
        'release': ActuatorState.CONTROLLER,  # the controller's drive again
    }
)

#: The name of each drive source, as ActuatorState spells its constant.
SOURCE_NAMES: Mapping[int, str] = MappingProxyType(
    {
        getattr(ActuatorState, name): name
        for name in ('CONTROLLER', 'CHARGE', 'DISCHARGE', 'HOLD', 'FAIL_SAFE')
    }
)


def source_name(source: int | None) -> str:
    """The name of drive source ``source`` ('none' for None, its number if unknown)."""
    return 'none' if source is None else SOURCE_NAMES.get(source, str(source))


#: ``std_srvs/Trigger`` ``actuator/<RENEW_SERVICE>``: the owner of a forced source (CHARGE,
#: DISCHARGE,
#: HOLD) renews its lease; refused when no forced source is in force. A lease not renewed within
#: the
#: simulator's ``forcing_lease_s`` lapses back to CONTROLLER.
RENEW_SERVICE = 'renew'
