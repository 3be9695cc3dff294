"""The autotune as users run it: `positioner cell`, then `positioner autotune` or the action."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.action import ActionClient

from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.srv import Autotune

pytestmark = pytest.mark.ros

TUNED = ('kp', 'ti_s', 'td_s', 'tr_s', 'x1_mm', 'x2_mm')


def positioner(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'positioner_bringup.cli', *args], capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.fixture
def cell(namespace, wait, probe):
    """`positioner cell` running in ``namespace``; yields a function that starts it with options."""
    processes: list[subprocess.Popen] = []

    def start(*options: str) -> None:
        processes.append(subprocess.Popen([sys.executable, '-m', 'positioner_bringup.cli', 'cell', '-n', namespace,
                                           *options], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        client = probe.create_client(Autotune, f'{namespace}/autotune')
        assert client.wait_for_service(timeout_sec=30.0), 'the cell did not come up'
        assert wait(lambda: controller_parameters(probe, namespace, wait, ('mode',)) is not None, 10.0)

    yield start
    for process in processes:
        process.send_signal(2)
        process.wait(timeout=20)


def call(probe, wait, srv_type, name, request, timeout_s: float = 10.0):
    client = probe.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=10.0), f'{name} not available'
    future = client.call_async(request)
    assert wait(future.done, timeout_s), f'{name} did not answer'
    return future.result()


def controller_parameters(probe, namespace, wait, names=TUNED + ('mode',)):
    response = call(probe, wait, GetParameters, f'{namespace}/positioner_controller/get_parameters',
                    GetParameters.Request(names=list(names)))
    if len(response.values) != len(names):
        return None
    return {name: (v.string_value if v.type == ParameterType.PARAMETER_STRING else v.double_value)
            for name, v in zip(names, response.values)}


def set_sim_parameter(probe, namespace, wait, name, value: float) -> None:
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
    assert call(probe, wait, SetParameters, f'{namespace}/actuator_sim/set_parameters', request).results[0].successful


@pytest.mark.parametrize('actuator', ['AT63SR5 Air Torque', '3271 Samson'])
def test_autotune_command_applies_what_it_reports(cell, probe, namespace, wait, actuator):
    cell('--actuator', actuator)
    done = positioner('autotune', '-n', namespace, '--json')
    assert done.returncode == 0, done.stdout + done.stderr
    response = json.loads(done.stdout)
    assert response['success'] and set(response) >= {'message', 't_up_s', 't_down_s', 'duration_s', *TUNED}
    after = controller_parameters(probe, namespace, wait)
    for name in TUNED:
        assert after[name] == pytest.approx(response[name], rel=1e-9), name
    assert after['mode'] == 'auto'
    assert response['duration_s'] < 20.0  # Fig. 21: 20 s at the smallest chamber volumes


def test_lost_supply_fails_the_autotune_with_its_cause_and_leaves_the_controller_as_it_was(cell, probe, namespace, wait):
    cell('--actuator', 'AT63SR5 Air Torque')
    before = controller_parameters(probe, namespace, wait)
    set_sim_parameter(probe, namespace, wait, 'fault_supply_factor', 0.0)
    done = positioner('autotune', '-n', namespace, '--json')
    response = json.loads(done.stdout)
    assert done.returncode == 1 and not response['success']
    assert 'supply' in response['message'] or 'no_motion' in response['message'], response['message']
    assert controller_parameters(probe, namespace, wait) == before


def test_a_cancelled_autotune_leaves_the_controller_as_it_was_and_a_second_request_is_refused(cell, probe, namespace, wait):
    cell('--actuator', 'R1-400 Polna')
    before = controller_parameters(probe, namespace, wait)
    action = ActionClient(probe, AutotuneAction, f'{namespace}/autotune')
    assert action.wait_for_server(timeout_sec=10.0)
    feedback = []
    goal = action.send_goal_async(AutotuneAction.Goal(apply=True), feedback_callback=lambda m: feedback.append(m.feedback))
    assert wait(goal.done)
    handle = goal.result()
    assert handle.accepted and wait(lambda: len(feedback) >= 2, 10.0)
    assert controller_parameters(probe, namespace, wait)['mode'] == 'manual'

    second = call(probe, wait, Autotune, f'{namespace}/autotune', Autotune.Request(apply=True))
    assert not second.success and 'already running' in second.message

    cancel = handle.cancel_goal_async()
    assert wait(cancel.done)
    result = handle.get_result_async()
    assert wait(result.done, 15.0)
    assert not result.result().result.success and 'cancel' in result.result().result.message
    assert controller_parameters(probe, namespace, wait) == before
    stamps = [f.elapsed_s for f in feedback]
    assert max(b - a for a, b in zip(stamps, stamps[1:])) <= 0.6  # feedback at least every 0.5 s


def test_autotune_without_a_running_cell_says_so(namespace):
    done = positioner('autotune', '-n', namespace, '--json', timeout_s=60.0)
    assert done.returncode == 2 and 'is the cell running' in done.stderr
