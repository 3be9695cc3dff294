"""`ros2 launch positioner_bringup cell.launch.py write_protect:=true`, driven with the upstream
`ros2` command line as a peer would: `ros2 param set`, `ros2 service call`, `ros2 action
send_goal` are refused with the protection's reason, `ros2 topic pub` of the set point still moves
the valve, and the cell runs on simulated time.

On main the launch file had no such argument: every write below went through.
"""

from __future__ import annotations

import os
import signal
import uuid

import pytest
from rclpy.qos import QoSProfile

from positioner_msgs.msg import PositionerStatus
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    SIM_NODE,
    STATUS_TOPIC,
    drive_service,
)
from positioner_runtime.write_protect import PARAMETER, REASON_PREFIX

pytestmark = pytest.mark.ros

LAUNCH = ('launch', 'positioner_bringup', 'cell.launch.py')
LAYOUTS = {'a process per node': (), 'one process': ('one_process:=true',)}
FOLLOW_BAND_PCT = 2.0


@pytest.fixture(scope='module', params=list(LAYOUTS))
def protected(request, ros2cli, tmp_path_factory):
    """A write-protected cell on simulated time, launched in each layout; its namespace."""
    log = tmp_path_factory.mktemp('protected') / 'launch.txt'
    namespace = f'/t_{uuid.uuid4().hex[:8]}'
    with log.open('w') as output:
        process = ros2cli.start(
            *LAUNCH,
            f'namespace:={namespace}',
            'write_protect:=true',
            'use_sim_time:=true',
            *LAYOUTS[request.param],
            output=output,
        )
    yield namespace
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=30.0)
        except Exception:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def test_the_launch_argument_is_described(ros2cli):
    done = ros2cli.run(*LAUNCH, '--show-args')
    assert f"'{PARAMETER}':" in done.stdout, done.stdout


def test_ros2_param_set_is_refused_with_the_reason_and_cannot_lift_the_protection(
    protected, ros2cli
):
    controller = f'{protected}/{CONTROLLER_NODE}'
    spin = (*ros2cli.NO_DAEMON, '--timeout', '10')
    protections = ros2cli.until_each(
        [
            ('param', 'get', f'{protected}/{node}', PARAMETER, *spin)
            for node in (SIM_NODE, CONTROLLER_NODE, AUTOTUNE_NODE)
        ],
        expect='is:',
    )
    assert all('Boolean value is: True' in got for got in protections), protections
    refused, lift = ros2cli.until_each(
        [
            ('param', 'set', controller, 'kp', '5.0', *spin),
            ('param', 'set', controller, PARAMETER, 'false', *spin),
        ],
        expect='Setting parameter',
    )
    assert f'Setting parameter failed: {REASON_PREFIX}: setting kp refused' in refused, refused
    assert 'Setting parameter failed' in lift and 'read-only' in lift, lift
    kp, sim_time = ros2cli.until_each(
        [
            ('param', 'get', controller, 'kp', *spin),
            ('param', 'get', controller, 'use_sim_time', *spin),
        ],
        expect='is:',
    )
    assert 'Double value is: 9.6' in kp, kp
    assert 'Boolean value is: True' in sim_time, sim_time


def test_ros2_service_call_and_action_send_goal_are_refused(protected, ros2cli):
    charge, autotune = ros2cli.until_each(
        [
            ('service', 'call', f'{protected}/{drive_service("charge")}', 'std_srvs/srv/Trigger'),
            (
                'service',
                'call',
                f'{protected}/{AUTOTUNE}',
                'positioner_msgs/srv/Autotune',
                '{apply: true}',
            ),
        ],
        expect='response:',
    )
    assert 'success=False' in charge and f'{REASON_PREFIX}: actuator/charge refused' in charge, (
        charge
    )
    assert 'success=False' in autotune and f'{REASON_PREFIX}: autotune refused' in autotune, (
        autotune
    )
    goal = ros2cli.until(
        'action',
        'send_goal',
        f'{protected}/{AUTOTUNE}',
        'positioner_msgs/action/Autotune',
        '{apply: true}',
        expect='Goal',
    )
    assert 'Goal was rejected' in goal, goal


def test_ros2_topic_pub_of_the_set_point_still_moves_the_valve_on_sim_time(
    protected, ros2cli, probe, wait
):
    statuses: list[PositionerStatus] = []
    probe.create_subscription(
        PositionerStatus, f'{protected}/{STATUS_TOPIC}', statuses.append, QoSProfile(depth=50)
    )
    assert wait(lambda: statuses and not statuses[-1].stale_input, 60.0), statuses[-1:]
    done = ros2cli.run(
        'topic',
        'pub',
        '--once',
        '-w',
        '1',
        f'{protected}/{COMMAND_TOPIC}',
        'std_msgs/msg/Float64',
        '{data: 60.0}',
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert wait(lambda: statuses[-1].command_pct == 60.0, 20.0), statuses[-1]
    assert wait(lambda: abs(statuses[-1].travel_pct - 60.0) < FOLLOW_BAND_PCT, 90.0, poll_s=0.1), (
        statuses[-1]
    )
