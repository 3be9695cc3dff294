"""`positioner cell --write-protect` and `positioner plant --write-protect`: a peer on the domain
can change nothing of the cell, and the set point still moves the valve.

On main neither command knew the option, and every write below was taken from anyone.
"""

from __future__ import annotations

import subprocess
import sys
import uuid

import pytest
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from actions import send_goal
from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_msgs.srv import Autotune, Signature
from positioner_runtime.drive_services import DRIVE_SERVICES, RENEW_SERVICE
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    SIGNATURE_SERVICE,
    SIM_NODE,
    STATE_TOPIC,
    STATUS_TOPIC,
    drive_service,
)
from positioner_runtime.processes import stop_processes
from positioner_runtime.write_protect import PARAMETER, REASON_PREFIX

pytestmark = pytest.mark.ros

CELL_NODES = (SIM_NODE, CONTROLLER_NODE, AUTOTUNE_NODE)
#: Within this of the command the stem follows it (the default settings hold it within 0.1 %).
FOLLOW_BAND_PCT = 2.0


@pytest.fixture
def positioner(tmp_path):
    """``positioner(*args)``: start the command (its output in a file); all stopped at the end."""
    started: list[subprocess.Popen] = []

    def start(*args: str) -> subprocess.Popen:
        output = (tmp_path / f'positioner_{len(started)}.txt').open('w')
        started.append(
            subprocess.Popen(
                [sys.executable, '-m', 'positioner_bringup.cli', *args],
                stdout=output,
                stderr=subprocess.STDOUT,
            )
        )
        return started[-1]

    yield start
    stop_processes(started, timeout_s=20.0)


def refused(result) -> bool:
    return not result.successful and result.reason.startswith(REASON_PREFIX)


def assert_no_write_goes_through(calls, probe, namespace, wait, tmp_path) -> None:
    """Every kind of write a peer has is refused with the protection's reason, and nothing
    changed."""
    before = calls.get_parameters(CONTROLLER_NODE, 'kp', 'mode')
    for node, name, value in (
        (CONTROLLER_NODE, 'kp', 5.0),
        (CONTROLLER_NODE, 'mode', 'manual'),
        (CONTROLLER_NODE, 'diagnostics.supply_low_fraction', 0.5),
        (SIM_NODE, 'fault_supply_factor', 0.0),
        (AUTOTUNE_NODE, 'rules_file', str(tmp_path / 'absent.yaml')),
    ):
        (result,) = calls.set_parameters(node, Parameter(name, value=value))
        assert refused(result), (node, name, result.reason)
    (atomic,) = calls.set_parameters(
        CONTROLLER_NODE, Parameter('kp', value=5.0), Parameter('ti_s', value=1.0), atomically=True
    )
    assert refused(atomic), atomic.reason
    (lift,) = calls.set_parameters(CONTROLLER_NODE, Parameter(PARAMETER, value=False))
    assert not lift.successful and 'read-only' in lift.reason, lift.reason

    for name in (*DRIVE_SERVICES, RENEW_SERVICE):
        response = calls.call(Trigger, drive_service(name), Trigger.Request())
        assert not response.success, name
        assert response.message.startswith(f'{REASON_PREFIX}: actuator/{name} refused'), (
            response.message
        )
    response = calls.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=20.0)
    assert not response.success and response.message.startswith(REASON_PREFIX), response.message
    signature = calls.call(Signature, SIGNATURE_SERVICE, Signature.Request(), timeout_s=20.0)
    assert not signature.success and signature.message.startswith(REASON_PREFIX), signature.message
    action = ActionClient(probe, AutotuneAction, f'{namespace}/{AUTOTUNE}')
    assert action.wait_for_server(timeout_sec=20.0)
    goal = send_goal(probe, action, AutotuneAction.Goal(apply=True))
    assert wait(goal.done, 20.0)
    assert not goal.result().accepted
    assert calls.get_parameters(CONTROLLER_NODE, 'kp', 'mode') == before


def assert_the_set_point_moves_the_valve(probe, namespace, wait, command_pct: float) -> None:
    statuses: list[PositionerStatus] = []
    probe.create_subscription(
        PositionerStatus, f'{namespace}/{STATUS_TOPIC}', statuses.append, QoSProfile(depth=50)
    )
    command = probe.create_publisher(Float64, f'{namespace}/{COMMAND_TOPIC}', 10)

    def commanded() -> bool:
        command.publish(Float64(data=command_pct))
        return bool(statuses) and statuses[-1].command_pct == command_pct

    assert wait(commanded, 20.0, poll_s=0.2), statuses[-1:] or 'no status'
    assert wait(
        lambda: abs(statuses[-1].travel_pct - command_pct) < FOLLOW_BAND_PCT, 90.0, poll_s=0.1
    ), statuses[-1]


def test_a_write_protected_cell_refuses_every_write_and_still_follows_the_set_point(
    positioner, probe, namespace, services, wait, tmp_path
):
    positioner('cell', '-n', namespace, '--write-protect')
    calls = services(probe, namespace, available_s=30.0)
    sources: set[int] = set()
    probe.create_subscription(
        ActuatorState,
        f'{namespace}/{STATE_TOPIC}',
        lambda msg: sources.add(msg.drive_source),
        qos_profile_sensor_data,
    )
    assert wait(lambda: len(calls.get_parameters(CONTROLLER_NODE, 'mode')) == 1, 30.0)
    assert calls.get_parameters(CONTROLLER_NODE, PARAMETER) == [True]
    assert wait(lambda: sources, 20.0), 'no actuator/state'

    assert_no_write_goes_through(calls, probe, namespace, wait, tmp_path)
    assert_the_set_point_moves_the_valve(probe, namespace, wait, 40.0)
    assert sources == {ActuatorState.CONTROLLER}, sources  # never forced, never failed safe


def test_a_write_protected_plant_protects_every_node_of_every_cell(
    positioner, probe, services, wait, tmp_path
):
    prefix = f't_{uuid.uuid4().hex[:8]}'
    plant = tmp_path / 'plant.yaml'
    plant.write_text(f'{prefix}/valve_a: R250 Polna\n{prefix}/valve_b: AT63SR5 Air Torque\n')
    positioner('plant', '--file', str(plant), '--write-protect')
    for cell in ('valve_a', 'valve_b'):
        calls = services(probe, f'/{prefix}/{cell}', available_s=30.0)
        for node in CELL_NODES:
            assert wait(lambda: calls.get_parameters(node, PARAMETER) == [True], 30.0), node
        (result,) = calls.set_parameters(CONTROLLER_NODE, Parameter('kp', value=5.0))
        assert refused(result), result.reason
        response = calls.call(Trigger, drive_service('charge'), Trigger.Request())
        assert not response.success and response.message.startswith(REASON_PREFIX)
