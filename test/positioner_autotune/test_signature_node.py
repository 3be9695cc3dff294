"""The signature test live: `positioner cell`, then `positioner signature` or the service, and the
cell restored."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from polling import interrupt_when
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data

from positioner_msgs.msg import ActuatorState
from positioner_msgs.srv import Signature
from positioner_runtime.names import CONTROLLER_NODE, SIGNATURE_SERVICE, SIM_NODE, STATE_TOPIC
from positioner_sim.presets import load_preset

pytestmark = pytest.mark.ros


def test_the_signature_command_measures_the_valve_and_restores_the_controller(
    cell, calls, probe, namespace, wait, tmp_path
):
    """3271 Samson at the default ramp (10 kPa/s, ~30 s of the cell's time; on sim time at 4 times
    real time, every node on the simulator's clock): the model's band h = 2 % of x1..x2 and bench
    40 + 80 y / 15 kPa at the stops y = 0.3 and 14.6 mm (41.6, 117.9 kPa); tolerances as the
    virtual-time test's (test_signature.py), where this preset measures 2.10 % and 41.6-117.9
    kPa."""
    params = load_preset('3271 Samson')
    cell('--actuator', params.name, '--use-sim-time', '--real-time-factor', '4')
    png = tmp_path / 'signature.png'
    done = subprocess.run(
        [
            sys.executable,
            '-m',
            'positioner_bringup.cli',
            'signature',
            '-n',
            namespace,
            '--json',
            '--area-cm2',
            str(params.area_cm2),
            '--plot',
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(done.stdout)
    assert result['success'], result['message']
    assert result['hysteresis_pct'] == pytest.approx(2.0, rel=0.10)
    assert result['bench_low_kpa'] == pytest.approx(41.6, abs=0.8)
    assert result['bench_high_kpa'] == pytest.approx(117.9, abs=0.8)
    assert result['friction_n'] == pytest.approx(result['friction_kpa'] * params.area_cm2 * 0.1)
    assert png.read_bytes()[:4] == b'\x89PNG'
    # Restored: the controller in AUTO as before, and the actuator on the controller's drive.
    assert calls.get_parameters(CONTROLLER_NODE, 'mode') == ['auto']
    sources = []
    probe.create_subscription(
        ActuatorState,
        f'{namespace}/{STATE_TOPIC}',
        lambda m: sources.append(m.drive_source),
        qos_profile_sensor_data,
    )
    assert wait(lambda: sources, 10.0)
    assert sources[-1] == ActuatorState.CONTROLLER


def test_a_bad_request_is_refused_with_the_reason_and_nothing_changes(
    cell, calls, ros2cli, namespace
):
    cell('--actuator', '3271 Samson')
    response = calls.call(
        Signature, SIGNATURE_SERVICE, Signature.Request(ramp_kpa_s=-1.0), timeout_s=10.0
    )
    assert not response.success and 'ramp_kpa_s' in response.message, response.message
    done = ros2cli.run(
        'service',
        'call',
        f'{namespace}/{SIGNATURE_SERVICE}',
        'positioner_msgs/srv/Signature',
        '{area_cm2: -5.0}',
        timeout_s=60.0,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert 'success=False' in done.stdout and 'area_cm2' in done.stdout, done.stdout
    assert calls.get_parameters(CONTROLLER_NODE, 'mode') == ['auto']


def test_a_failed_signature_restores_the_controller_and_the_drive(cell, calls, wait):
    """A stuck stem: the ramp reaches 95 % of the 600 kPa supply (5.7 s at 100 kPa/s of the cell's
    time; on sim time at 4 times real time, as the first test) with no motion."""
    cell('--actuator', '3271 Samson', '--use-sim-time', '--real-time-factor', '4')
    (result,) = calls.set_parameters(SIM_NODE, Parameter('fault_stuck', value=True))
    assert result.successful, result.reason
    response = calls.call(
        Signature, SIGNATURE_SERVICE, Signature.Request(ramp_kpa_s=100.0), timeout_s=120.0
    )
    assert not response.success
    assert 'no motion' in response.message and 'controller restored' in response.message, (
        response.message
    )
    assert calls.get_parameters(CONTROLLER_NODE, 'mode') == ['auto']


def test_ctrl_c_of_the_command_cancels_the_sweep_and_restores_the_controller(
    cell, calls, namespace
):
    cell('--actuator', '3271 Samson')
    process = subprocess.Popen(
        [sys.executable, '-m', 'positioner_bringup.cli', 'signature', '-n', namespace, '--json'],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    out, err = interrupt_when(
        process, lambda: calls.get_parameters(CONTROLLER_NODE, 'mode') == ['manual'], 30.0
    )
    assert process.returncode == 1, out + err
    result = json.loads(out)
    assert not result['success'] and 'cancelled' in result['message'], result['message']
    assert calls.get_parameters(CONTROLLER_NODE, 'mode') == ['auto']
