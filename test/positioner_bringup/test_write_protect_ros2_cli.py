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
SPIN = ('--no-daemon', '--spin-time', '3', '--timeout', '10')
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


def ros2_until(ros2cli, wait, *args: str, expect: str, timeout_s: float = 60.0) -> str:
    """``ros2 ARGS`` until its output has ``expect`` (the nodes are being discovered); the
    output."""
    outputs = []

    def attempt() -> bool:
        done = ros2cli.run(*args, timeout_s=timeout_s)
        outputs.append(done.stdout + done.stderr)
        return expect in outputs[-1]

    assert wait(attempt, timeout_s, poll_s=0.5), outputs[-1]
    return outputs[-1]


def test_the_launch_argument_is_described(ros2cli):
    done = ros2cli.run(*LAUNCH, '--show-args')
    assert f"'{PARAMETER}':" in done.stdout, done.stdout


def test_ros2_param_set_is_refused_with_the_reason_and_cannot_lift_the_protection(
    protected, ros2cli, wait
):
    controller = f'{protected}/{CONTROLLER_NODE}'
    for node in (SIM_NODE, CONTROLLER_NODE, AUTOTUNE_NODE):
        assert 'Boolean value is: True' in ros2_until(
            ros2cli, wait, 'param', 'get', f'{protected}/{node}', PARAMETER, *SPIN, expect='is:'
        )
    refused = ros2_until(
        ros2cli, wait, 'param', 'set', controller, 'kp', '5.0', *SPIN, expect='Setting parameter'
    )
    assert f'Setting parameter failed: {REASON_PREFIX}: setting kp refused' in refused, refused
    lift = ros2_until(
        ros2cli,
        wait,
        'param',
        'set',
        controller,
        PARAMETER,
        'false',
        *SPIN,
        expect='Setting parameter',
    )
    assert 'Setting parameter failed' in lift and 'read-only' in lift, lift
    assert 'Double value is: 9.6' in ros2_until(
        ros2cli, wait, 'param', 'get', controller, 'kp', *SPIN, expect='is:'
    )
    assert 'Boolean value is: True' in ros2_until(
        ros2cli, wait, 'param', 'get', controller, 'use_sim_time', *SPIN, expect='is:'
    )


def test_ros2_service_call_and_action_send_goal_are_refused(protected, ros2cli, wait):
    charge = ros2_until(
        ros2cli,
        wait,
        'service',
        'call',
        f'{protected}/{drive_service("charge")}',
        'std_srvs/srv/Trigger',
        expect='response:',
    )
    assert 'success=False' in charge and f'{REASON_PREFIX}: actuator/charge refused' in charge, (
        charge
    )
    autotune = ros2_until(
        ros2cli,
        wait,
        'service',
        'call',
        f'{protected}/{AUTOTUNE}',
        'positioner_msgs/srv/Autotune',
        '{apply: true}',
        expect='response:',
    )
    assert 'success=False' in autotune and f'{REASON_PREFIX}: autotune refused' in autotune, (
        autotune
    )
    goal = ros2_until(
        ros2cli,
        wait,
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
