"""The autotune as users run it: `positioner cell`, then `positioner autotune` or the action."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml
from rclpy.action import ActionClient
from rclpy.parameter import Parameter

from actions import in_executor, send_goal
from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.msg import ActuatorState
from positioner_msgs.srv import Autotune, Signature
from positioner_runtime.files import owner_kind
from positioner_runtime.names import AUTOTUNE, AUTOTUNE_NODE, CONTROLLER_NODE, SIM_NODE
from positioner_sim.presets import load_preset
from rclpy.qos import qos_profile_sensor_data

pytestmark = pytest.mark.ros

TUNED = (
    'kp',
    'ti_s',
    'td_s',
    'tr_s',
    'x1_mm',
    'x2_mm',
    't_up_s',
    't_down_s',
)  # the time constants scale the diagnostics


def positioner(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'positioner_bringup.cli', *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def controller_parameters(calls, names=TUNED + ('mode',)):
    values = calls.get_parameters(CONTROLLER_NODE, *names)
    return dict(zip(names, values)) if len(values) == len(names) else None


def set_sim_parameter(calls, name, value: float) -> None:
    (result,) = calls.set_parameters(SIM_NODE, Parameter(name, value=value))
    assert result.successful, result.reason


@pytest.mark.parametrize('actuator', ['AT63SR5 Air Torque', '3271 Samson'])
def test_autotune_command_applies_what_it_reports(cell, calls, probe, namespace, wait, actuator):
    cell('--actuator', actuator)
    done = positioner('autotune', '-n', namespace, '--json')
    assert done.returncode == 0, done.stdout + done.stderr
    response = json.loads(done.stdout)
    assert response['success'] and set(response) >= {
        'message',
        't_up_s',
        't_down_s',
        'duration_s',
        *TUNED,
    }
    after = controller_parameters(calls)
    for name in TUNED:
        assert after[name] == pytest.approx(response[name], rel=1e-9), name
    assert after['mode'] == 'auto'
    assert response['duration_s'] < 20.0  # Fig. 21: 20 s at the smallest chamber volumes


def test_the_quick_method_through_the_service_applies_what_it_reports_in_less_time(
    cell, calls, namespace
):
    cell('--actuator', '37-9 Masoneilan')
    response = calls.call(
        Autotune, AUTOTUNE, Autotune.Request(apply=True, method='quick'), timeout_s=60.0
    )
    assert response.success, response.message
    assert response.message.startswith('identified (quick) ')
    # Table 2: T_up 0.93 s, T_down 2.07 s (full Algorithm 1 measures them within 0.2 % on this
    # preset)
    assert response.t_up_s == pytest.approx(0.93, rel=0.03) and response.t_down_s == pytest.approx(
        2.07, rel=0.03
    )
    after = controller_parameters(calls)
    for name in TUNED:
        assert after[name] == pytest.approx(getattr(response, name), rel=1e-9), name
    assert after['mode'] == 'auto'
    # Full takes 8.7 s of simulated time here, quick 4.9 s; the wall clock this reports adds the
    # service
    # round trips, and a cell on a busy machine may fall behind real time: only shorter than full
    # is asserted.
    assert response.duration_s < 8.7


def test_lost_supply_fails_the_autotune_with_its_cause_and_leaves_the_controller_as_it_was(
    cell, calls, probe, namespace, wait
):
    cell('--actuator', 'AT63SR5 Air Torque')
    before = controller_parameters(calls)
    set_sim_parameter(calls, 'fault_supply_factor', 0.0)
    done = positioner('autotune', '-n', namespace, '--json')
    response = json.loads(done.stdout)
    assert done.returncode == 1 and not response['success']
    assert 'supply' in response['message'] or 'no_motion' in response['message'], response[
        'message'
    ]
    assert controller_parameters(calls) == before


def test_a_cancelled_autotune_leaves_the_controller_as_it_was_and_a_second_request_is_refused(
    cell, calls, probe, namespace, wait
):
    cell('--actuator', 'R1-400 Polna')
    before = controller_parameters(calls)
    action = ActionClient(probe, AutotuneAction, f'{namespace}/{AUTOTUNE}')
    assert action.wait_for_server(timeout_sec=10.0)
    feedback = []
    goal = send_goal(
        probe,
        action,
        AutotuneAction.Goal(apply=True),
        feedback_callback=lambda m: feedback.append(m.feedback),
    )
    assert wait(goal.done)
    handle = goal.result()
    assert handle.accepted and wait(lambda: len(feedback) >= 2, 10.0)
    assert controller_parameters(calls)['mode'] == 'manual'

    second = calls.call(Autotune, AUTOTUNE, Autotune.Request(apply=True))
    assert not second.success and 'already running' in second.message

    cancel = in_executor(probe, handle.cancel_goal_async)
    assert wait(cancel.done)
    result = in_executor(probe, handle.get_result_async)
    assert wait(result.done, 15.0)
    assert not result.result().result.success and 'cancel' in result.result().result.message
    assert controller_parameters(calls) == before
    stamps = [f.elapsed_s for f in feedback]
    assert max(b - a for a, b in zip(stamps, stamps[1:])) <= 0.6  # feedback at least every 0.5 s


def test_autotune_without_a_running_cell_says_so(namespace):
    done = positioner('autotune', '-n', namespace, '--json', timeout_s=60.0)
    assert done.returncode == 2 and 'is the cell running' in done.stderr


@pytest.mark.parametrize('mode', ['manual', 'auto'])
def test_an_applied_autotune_leaves_the_controller_in_the_mode_of_the_request(cell, calls, mode):
    """On main the controller was always left in auto, a valve held in manual included."""
    cell('--actuator', 'AT63SR5 Air Torque')
    (result,) = calls.set_parameters(CONTROLLER_NODE, Parameter('mode', value=mode))
    assert result.successful, result.reason
    response = calls.call(
        Autotune, AUTOTUNE, Autotune.Request(apply=True, method='quick'), timeout_s=60.0
    )
    assert response.success, response.message
    assert response.controller_mode == mode, response.controller_mode
    assert response.message.endswith(f'controller {mode}'), response.message
    after = controller_parameters(calls)
    assert after['mode'] == mode
    for name in TUNED:
        assert after[name] == pytest.approx(getattr(response, name), rel=1e-9), name


def test_save_to_writes_a_new_file_or_its_own_and_never_over_a_foreign_one(
    cell, calls, namespace, tmp_path
):
    """On main save_to took an existing foreign file and the next applied autotune wrote YAML over
    it. Now: refused when set, and a foreign file that appears at the path afterwards is left as it
    is (the settings are applied all the same); a file the autotune wrote is rewritten."""
    cell('--actuator', 'AT63SR5 Air Torque')
    # Three applied autotunes: on a loaded machine the controller may take over the default 2 s.
    (slack,) = calls.set_parameters(AUTOTUNE_NODE, Parameter('service_timeout_s', value=10.0))
    assert slack.successful, slack.reason

    def set_save_to(path) -> object:
        (result,) = calls.set_parameters(AUTOTUNE_NODE, Parameter('save_to', value=str(path)))
        return result

    def applied_autotune():
        for _ in range(3):  # what is tested is the file: an overloaded host's failure (readings
            # lost, a lease lapsed) is run again, as the message says
            response = calls.call(
                Autotune, AUTOTUNE, Autotune.Request(apply=True, method='quick'), timeout_s=60.0
            )
            if response.success:
                break
        assert response.success, response.message
        return response

    foreign_bytes = b'# my own notes\nkp: 1.0\n'
    foreign = tmp_path / 'foreign.yaml'
    foreign.write_bytes(foreign_bytes)
    refused = set_save_to(foreign)
    assert not refused.successful and "is not positioner's own controller settings file" in (
        refused.reason
    ), refused.reason

    late = tmp_path / 'late.yaml'
    assert set_save_to(late).successful
    late.write_bytes(foreign_bytes)  # appears after save_to was accepted
    response = applied_autotune()
    assert late.read_bytes() == foreign_bytes and foreign.read_bytes() == foreign_bytes
    assert f"applied (not saved: {late} exists and is not positioner's own" in response.message
    assert controller_parameters(calls)['kp'] == pytest.approx(response.kp, rel=1e-9)

    own = tmp_path / 'tuned.yaml'
    assert set_save_to(own).successful
    controller = f'{namespace}/{CONTROLLER_NODE}'
    for _ in range(2):  # written, then rewritten: it is the autotune's own
        response = applied_autotune()
        data = own.read_bytes()
        assert owner_kind(data) == 'controller settings'
        saved = yaml.safe_load(data)[controller]['ros__parameters']
        assert saved == pytest.approx({name: getattr(response, name) for name in TUNED}, rel=1e-12)
    assert sorted(os.listdir(tmp_path)) == ['foreign.yaml', 'late.yaml', 'tuned.yaml']


def test_out_of_service_refuses_the_autotune_and_the_signature_and_the_valve_stays(
    cell, calls, probe, namespace, wait
):
    """On main the autotune ran: the valve was stroked 55 % of its range and left in auto."""
    cell('--actuator', 'AT63SR5 Air Torque')
    travel_mm = []
    probe.create_subscription(
        ActuatorState,
        f'{namespace}/actuator/state',
        lambda m: travel_mm.append(m.travel_mm),
        qos_profile_sensor_data,
    )
    (result,) = calls.set_parameters(CONTROLLER_NODE, Parameter('mode', value='out_of_service'))
    assert result.successful, result.reason
    assert wait(lambda: len(travel_mm) > 10)
    before = controller_parameters(calls)
    start = len(travel_mm)
    response = calls.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=60.0)
    assert not response.success and 'out_of_service' in response.message, response.message
    assert response.controller_mode == 'out_of_service'
    signature = calls.call(Signature, 'signature', Signature.Request(), timeout_s=60.0)
    assert not signature.success and 'out_of_service' in signature.message, signature.message
    assert signature.controller_mode == 'out_of_service'
    assert wait(lambda: len(travel_mm) > start + 100)  # the stem watched during both and after
    assert controller_parameters(calls) == before
    params = load_preset('AT63SR5 Air Torque')
    span_mm = abs(params.stop_charged_mm - params.stop_discharged_mm)
    moved = max(travel_mm[start:]) - min(travel_mm[start:])
    assert moved < 0.01 * span_mm, f'the stem moved {moved:.3f} mm of {span_mm:.1f}'
