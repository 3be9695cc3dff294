"""Every topic, service, action and node name of a cell, written once.

Topics and services are relative (resolved in the cell's namespace), but ``/diagnostics``, which is
global as diagnostic aggregators expect. The nodes, the recorder, the offline lab (which looks a
bag's topics up by these names), the CLI, the benchmarks and the tests import them from here. The
drive services' short names and the source each puts in force are
:data:`positioner_runtime.drive_services.DRIVE_SERVICES`; :func:`drive_service` names their
services. No imports: a pure module any core, test or tool may load.
"""

from __future__ import annotations

__all__ = [
    'AUTOTUNE',
    'AUTOTUNE_NODE',
    'AUTOTUNE_SAMPLER_NODE',
    'CLOCK_TOPIC',
    'COMMAND_TOPIC',
    'CONTROLLER_NODE',
    'DIAGNOSTICS_TOPIC',
    'DRIVE_TOPIC',
    'FOXGLOVE_NODE',
    'HMI_NODE',
    'MANUAL_DRIVE_TOPIC',
    'PLAYER_NODE',
    'RECORDER_NODE',
    'SIGNATURE_CANCEL_SERVICE',
    'SIGNATURE_SERVICE',
    'SIM_NODE',
    'SIM_STATUS',
    'STATE_TOPIC',
    'STATUS_TOPIC',
    'drive_service',
    'sampler_node',
]

# --- topics -----------------------------------------------------------------------------------
#: positioner_msgs/ActuatorState at 400 Hz, from the simulator.
STATE_TOPIC = 'actuator/state'
#: std_msgs/Float64 at 400 Hz, the controller's (or the signature test's) drive to the I/P.
DRIVE_TOPIC = 'actuator/drive'
#: std_msgs/Float64, the set point in % of travel.
COMMAND_TOPIC = 'positioner/command'
#: std_msgs/Float64, the manual drive: in MANUAL the controller publishes it as its drive
#: (forwarded
#: as it comes, and each cycle while fresh), the hold drive once it stops; the owner of an
#: experiment that drives the stem itself (the signature test) publishes it.
MANUAL_DRIVE_TOPIC = 'positioner/manual_drive'
#: positioner_msgs/PositionerStatus, the controller's status.
STATUS_TOPIC = 'positioner/status'
#: diagnostic_msgs/DiagnosticArray of every node.
DIAGNOSTICS_TOPIC = '/diagnostics'
#: rosgraph_msgs/Clock, the cell's simulated time under ``use_sim_time``: its simulator publishes
#: it and the cell's other nodes follow it. Relative, unlike ROS's ``/clock``, so that two cells
#: on sim time on one domain never mix their clocks (``/clock`` itself for a cell at the root).
CLOCK_TOPIC = 'clock'

# --- services and actions ---------------------------------------------------------------------
#: The autotune node's positioner_msgs/srv/Autotune service and action/Autotune action.
AUTOTUNE = 'autotune'
#: The autotune node's positioner_msgs/srv/Signature service, and its std_srvs/Trigger cancel.
SIGNATURE_SERVICE = 'signature'
SIGNATURE_CANCEL_SERVICE = 'signature/cancel'

# --- nodes ------------------------------------------------------------------------------------
SIM_NODE = 'actuator_sim'
#: The simulator's status on /diagnostics is named ``<its full node name>: SIM_STATUS``.
SIM_STATUS = 'actuator'
CONTROLLER_NODE = 'positioner_controller'
AUTOTUNE_NODE = 'positioner_autotune'
RECORDER_NODE = 'bag_recorder'
#: ``positioner bag play``'s node: it publishes a bag's topics under their recorded names.
PLAYER_NODE = 'bag_player'
#: ``positioner foxglove``'s node: a Foxglove WebSocket server showing the cell's topics.
FOXGLOVE_NODE = 'foxglove_bridge'
#: ``positioner hmi``'s node: the plant's web page.
HMI_NODE = 'positioner_hmi'


def drive_service(name: str) -> str:
    """The std_srvs/Trigger service ``actuator/<name>`` of a drive source (a key of
    :data:`positioner_runtime.drive_services.DRIVE_SERVICES`)."""
    return f'actuator/{name}'


def sampler_node(node_name: str) -> str:
    """The hidden node (``_`` first: ``ros2 node list -a`` only) that samples for ``node_name``."""
    return f'_{node_name}_sampler'


AUTOTUNE_SAMPLER_NODE = sampler_node(AUTOTUNE_NODE)
