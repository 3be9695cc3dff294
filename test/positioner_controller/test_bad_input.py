"""positioner_controller under bad input: every value refused with a reason, the last good state
kept.

test_controller_node.py already shows a NaN travel ignored, bad commands (NaN, inf, 100.5, -1)
counted with the last good one kept, and one bad value per setting refused; this file covers the
rest: every parameter with every kind of bad value, absurd travels, and bad start-up values and
params files.
"""

from __future__ import annotations

import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64

from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    STATE_TOPIC,
    STATUS_TOPIC,
)

pytestmark = pytest.mark.ros

RATE_HZ = 400.0
DEFAULTS = {
    'kp': 9.6,
    'ti_s': 61.0,
    'td_s': 0.07,
    'tr_s': 15.2,
    'x1_mm': 0.0,
    'x2_mm': 20.0,
    'action': 'direct',
    'derivative_filter_n': 10.0,
    'integral_deadband': 0.0005,
    'mode': 'auto',
    'rate_hz': 400.0,
    'status_rate_hz': 25.0,
    'trigger': 'sample',
}


class Bench:
    """A controller process with the probe playing its actuator: travel_mm published at 400 Hz."""

    def __init__(self, process, probe, namespace: str, services) -> None:
        self.process, self.namespace, self.services = (
            process,
            namespace,
            services(probe, namespace),
        )
        self.travel_mm = 5.0
        self.drives: list[float] = []
        self.statuses: list[PositionerStatus] = []
        self.diagnostics: list[dict[str, str]] = []
        self.state_pub = probe.create_publisher(
            ActuatorState, f'{namespace}/{STATE_TOPIC}', qos_profile_sensor_data
        )
        probe.create_subscription(
            Float64,
            f'{namespace}/{DRIVE_TOPIC}',
            lambda m: self.drives.append(m.data),
            qos_profile_sensor_data,
        )
        probe.create_subscription(
            PositionerStatus, f'{namespace}/{STATUS_TOPIC}', self.statuses.append, 10
        )
        probe.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 10)
        self._clock = probe.get_clock()
        probe.create_timer(1.0 / RATE_HZ, lambda: self.publish_state(self.travel_mm))

    def publish_state(self, travel_mm: float) -> None:
        """A sample stamped now, as a sensor stamps it: the controller runs a cycle on each fresh
        one."""
        msg = ActuatorState(travel_mm=travel_mm)
        msg.header.stamp = self._clock.now().to_msg()
        self.state_pub.publish(msg)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.diagnostics += [
            values_of(s)
            for s in msg.status
            if s.name == f'{self.namespace}/{CONTROLLER_NODE}: control loop'
        ]

    def set(self, name: str, value):
        return self.services.set_parameters(CONTROLLER_NODE, Parameter(name, value=value))[0]

    def get(self, *names: str) -> list:
        return self.services.get_parameters(CONTROLLER_NODE, *names)


@pytest.fixture
def bench(launch, fast_probe, namespace, wait, services) -> Bench:
    process = launch('positioner_controller', 'positioner_controller', namespace=namespace)
    running = Bench(process, fast_probe, namespace, services)
    assert wait(lambda: running.statuses and not running.statuses[-1].stale_input, 20.0), (
        'the controller is not up'
    )
    return running


def test_every_parameter_refuses_every_kind_of_bad_value_and_keeps_the_last_good_one(bench):
    doubles = (
        'kp',
        'ti_s',
        'td_s',
        'tr_s',
        'x1_mm',
        'x2_mm',
        'derivative_filter_n',
        'integral_deadband',
    )
    beyond = {
        'kp': [0.0, 100.5],
        'ti_s': [0.0, 1e5],
        'td_s': [-0.1, 10.5],
        'tr_s': [-1.0, 601.0],
        'x1_mm': [-1001.0, 1e300],
        'x2_mm': [1001.0, -1e300],
        'derivative_filter_n': [0.5, 101.0],
        'integral_deadband': [-0.001, 0.06],
    }
    attempts = [
        (name, value)
        for name in doubles
        for value in [*beyond[name], math.nan, math.inf, -math.inf, 'fast', 2, True, [1.0, 2.0]]
    ]
    attempts += [
        (name, value) for name in ('action', 'mode') for value in ('', 'AUTO', 3, 1.5, ['direct'])
    ]
    attempts += [('rate_hz', 100.0), ('status_rate_hz', 50.0), ('trigger', 'timer')]
    for name, value in attempts:
        result = bench.set(name, value)
        assert not result.successful and result.reason, (name, value)
    assert dict(zip(DEFAULTS, bench.get(*DEFAULTS))) == DEFAULTS
    status = bench.statuses[-1]
    assert (status.kp, status.ti_s, status.td_s, status.tr_s, status.mode) == (
        9.6,
        61.0,
        0.07,
        15.2,
        PositionerStatus.AUTO,
    )
    assert bench.process.poll() is None


@pytest.mark.parametrize('absurd_mm', [math.inf, -math.inf, 1e308, -5000.0])
def test_an_absurd_travel_is_refused_and_leaves_the_loop_as_it_was(bench, wait, absurd_mm):
    """A travel no valve of the controller's range (+-1000 mm) can have is a sensor fault: one such
    sample must not kick the derivative (1e308 would make it infinite for good) nor the
    setpoint."""
    assert wait(lambda: len(bench.drives) > 20)
    resting = bench.statuses[-1]
    assert abs(bench.drives[-1]) < 0.05  # holding at the first travel: no command yet
    published_at = len(bench.drives)
    bench.publish_state(absurd_mm)
    # First the evidence that it arrived: the controller counted it as refused ...
    assert wait(lambda: any(d['rejected_states'] == '1' for d in bench.diagnostics), 5.0)
    drives, statuses = len(bench.drives), len(bench.statuses)
    # ... then the loop, on the good samples after it, is as it was.
    assert wait(lambda: len(bench.drives) > drives + 20 and len(bench.statuses) > statuses)
    assert max(abs(d) for d in bench.drives[published_at:]) < 0.05
    last = bench.statuses[-1]
    assert (last.setpoint_pct, last.travel_pct) == (resting.setpoint_pct, resting.travel_pct)


def test_the_start_up_is_logged_and_a_bad_first_command_keeps_no_command(bench, wait):
    publisher = bench.services.probe.create_publisher(
        Float64, f'{bench.namespace}/{COMMAND_TOPIC}', 10
    )
    assert wait(lambda: publisher.get_subscription_count() > 0, 10.0)
    publisher.publish(Float64(data=math.nan))
    assert wait(lambda: any(d['rejected_commands'] == '1' for d in bench.diagnostics), 5.0)
    assert (
        math.isnan(bench.statuses[-1].command_pct) and bench.statuses[-1].header.frame_id == 'stem'
    )
    bench.process.send_signal(2)
    output, _ = bench.process.communicate(timeout=10.0)
    assert 'controlling at 400 Hz' in output and 'kp 9.6' in output, (
        output
    )  # the settings it starts with
    assert 'positioner/command rejected' in output and 'no command received yet' in output, output
    assert 'keeping None' not in output, output


@pytest.mark.parametrize(
    ('arguments', 'named'),
    [
        (['-p', 'kp:=fast'], 'kp'),
        (['-p', 'ti_s:=61'], 'ti_s'),  # an integer for a double
        (['-p', 'td_s:=.inf'], 'td_s'),
        (['-p', 'mode:=automatic'], "mode='automatic'"),
        (['-p', 'rate_hz:=0.0'], 'rate_hz'),
    ],
)
def test_a_bad_start_up_value_exits_1_with_one_line_naming_it(
    launch, namespace, one_line_exit, arguments, named
):
    assert named in one_line_exit(
        launch('positioner_controller', 'positioner_controller', *arguments, namespace=namespace)
    )


def test_a_hostile_params_file_is_data_never_code(launch, namespace, tmp_path):
    """rcl reads params files with its own YAML parser: a Python tag is not executed, the value it
    leaves (a list of strings) is refused by the parameter's type, and the node does not start."""
    witness = tmp_path / 'executed'
    params = tmp_path / 'hostile.yaml'
    params.write_text(
        f'/**:\n  ros__parameters:\n    kp: !!python/object/apply:os.system ["touch {witness}"]\n'
    )
    process = launch(
        'positioner_controller',
        'positioner_controller',
        '--params-file',
        str(params),
        namespace=namespace,
    )
    output, _ = process.communicate(timeout=20.0)
    assert process.returncode == 1 and "'kp'" in output and 'Traceback' not in output, output
    assert not witness.exists()


@pytest.mark.parametrize(
    'content', ['/**:\n  ros__parameters:\n    kp: [1.0,\n', None], ids=['truncated', 'missing']
)
def test_a_truncated_or_missing_params_file_stops_the_node_naming_the_file(
    launch, namespace, one_line_exit, tmp_path, content
):
    params = tmp_path / 'params.yaml'
    if content is not None:
        params.write_text(content)
    process = launch(
        'positioner_controller',
        'positioner_controller',
        '--params-file',
        str(params),
        namespace=namespace,
    )
    output = one_line_exit(process, returncode=2)  # a usage error, as argparse's
    assert f"Couldn't parse params file: '--params-file {params}'" in output, output


def test_a_malformed_remap_stops_the_node_with_one_line(launch, namespace, one_line_exit):
    process = launch(
        'positioner_controller', 'positioner_controller', '-r', 'no rule', namespace=namespace
    )
    assert "Couldn't parse remap rule: '-r no rule'" in one_line_exit(process, returncode=2)


def test_a_flood_of_refused_states_costs_one_log_line_and_counts_the_rest(context, monkeypatch):
    """Any peer may publish actuator/state: each refusal is counted in the loop's diagnostics,
    but a flood writes one line per WARN_THROTTLE_S, built by the node's own rate limit, before
    rclpy's logger is reached (which looks up its caller's source file on every call, throttled
    or not: about 0.6 ms each, most of a core for a flood of 1 kHz)."""
    from rclpy.impl.rcutils_logger import RcutilsLogger

    from positioner_controller.controller_node import PositionerControllerNode

    lines: list[str] = []
    monkeypatch.setattr(
        RcutilsLogger, 'warning', lambda _self, message, **_kw: lines.append(message)
    )
    node = PositionerControllerNode(context=context)
    refused = serialize_message(ActuatorState(travel_mm=1e6))
    try:
        for _ in range(1000):
            node._on_state_serialized(refused)
        assert node._window.rejected_states == 1000
        assert len(lines) == 1 and 'travel_mm=1000000.0 ignored' in lines[0], lines[:3]
    finally:
        node.destroy_node()
