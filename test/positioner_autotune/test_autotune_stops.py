"""A stopped or killed autotune leaves nothing forced, the controller as the request found it."""

from __future__ import annotations

import signal

import pytest
from rclpy.action import ActionClient
from rclpy.qos import qos_profile_sensor_data

from actions import send_goal
from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.msg import ActuatorState, PositionerStatus

pytestmark = pytest.mark.ros

#: A slow actuator: its first charge lasts seconds, time to stop the autotune while it charges.
ACTUATOR = 'R1-400 Polna'
#: A stopped owner has cleaned up within 2 s (a killed one: test_faults_in_cell, its lease lapses).
CLEANUP_S = 2.0


class Watch:
    """The probe's view of a cell: the latest drive source and controller mode."""

    def __init__(self, probe, namespace: str) -> None:
        self.sources: list[int] = []
        self.modes: list[int] = []
        probe.create_subscription(
            ActuatorState,
            f'{namespace}/actuator/state',
            lambda m: self.sources.append(m.drive_source),
            qos_profile_sensor_data,
        )
        probe.create_subscription(
            PositionerStatus,
            f'{namespace}/positioner/status',
            lambda m: self.modes.append(m.mode),
            10,
        )

    def charging_in_manual(self) -> bool:
        return (
            bool(self.sources and self.modes)
            and self.sources[-1] == ActuatorState.CHARGE
            and self.modes[-1] == PositionerStatus.MANUAL
        )

    def released_in_auto(self) -> bool:
        return (
            bool(self.sources and self.modes)
            and self.sources[-1] == ActuatorState.CONTROLLER
            and self.modes[-1] == PositionerStatus.AUTO
        )


def start_autotune(probe, namespace: str, wait, watch: Watch) -> None:
    """Send an autotune goal and return once the actuator charges with the controller in manual."""
    action = ActionClient(probe, AutotuneAction, f'{namespace}/autotune')
    assert action.wait_for_server(timeout_sec=30.0), 'no autotune action'
    assert wait(lambda: watch.modes and watch.modes[-1] == PositionerStatus.AUTO, 20.0)
    goal = send_goal(probe, action, AutotuneAction.Goal(apply=True))
    assert wait(goal.done, 10.0) and goal.result().accepted
    assert wait(watch.charging_in_manual, 20.0), 'the autotune did not start charging'


def three_processes(launch, namespace: str) -> dict[str, object]:
    """The cell's nodes as separate processes (as ``ros2 run`` or ``ros2 launch`` start them)."""
    return {
        'sim': launch(
            'positioner_sim', 'actuator_sim', '-p', f'actuator:={ACTUATOR}', namespace=namespace
        ),
        'controller': launch(
            'positioner_controller', 'positioner_controller', namespace=namespace
        ),
        'autotune': launch('positioner_autotune', 'positioner_autotune', namespace=namespace),
    }


def test_sigterm_of_the_autotune_process_mid_run_releases_the_actuator_and_restores_the_mode(
    launch, probe, namespace, wait
):
    """On main the node was destroyed mid-experiment: CHARGE stayed in force, the controller in
    manual."""
    processes = three_processes(launch, namespace)
    watch = Watch(probe, namespace)
    start_autotune(probe, namespace, wait, watch)
    processes['autotune'].send_signal(signal.SIGTERM)
    assert wait(watch.released_in_auto, CLEANUP_S), (watch.sources[-1:], watch.modes[-1:])
    output, _ = processes['autotune'].communicate(timeout=20.0)
    assert processes['autotune'].returncode == 0, output
    assert 'Traceback' not in output, output


def test_sigterm_of_the_one_process_cell_mid_run_releases_the_actuator_and_restores_the_mode_first(
    cell, probe, namespace, wait
):
    """`positioner cell` hosts the three nodes in one process: the autotune's stop hook runs while
    the simulator and the controller still spin, so that they are released and restored first."""
    process = cell('--actuator', ACTUATOR)
    watch = Watch(probe, namespace)
    start_autotune(probe, namespace, wait, watch)
    process.send_signal(signal.SIGTERM)
    assert wait(watch.released_in_auto, CLEANUP_S), (watch.sources[-1:], watch.modes[-1:])
    output, _ = process.communicate(timeout=20.0)
    assert process.returncode == 0, output
    assert 'Traceback' not in output, output
