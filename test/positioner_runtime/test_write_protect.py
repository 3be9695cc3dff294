"""Write protection (`write_protect`) and the rate-limited log, on their own and on each node.

A node started with ``write_protect:=true`` must refuse a write of every parameter it has, with a
reason naming the protection, and must keep refusing: the parameter itself is read-only. The values
given at start (``use_sim_time`` among them) must still take effect.
"""

from __future__ import annotations

import pytest
from rclpy.parameter import Parameter

from positioner_runtime.rate_limit import RateLimitedLog
from positioner_runtime.write_protect import PARAMETER, REASON_PREFIX, WriteProtection


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def test_an_unprotected_node_refuses_nothing_and_logs_nothing():
    lines: list[str] = []
    protection = WriteProtection(False, lines.append)
    assert protection.refusal('actuator/charge') == ''
    assert protection.parameters_refusal(['kp'], lambda _name: True) == ''
    assert lines == []


def test_a_refusal_names_the_protection_and_what_was_refused_and_is_logged():
    lines: list[str] = []
    reason = WriteProtection(True, lines.append).refusal('actuator/charge')
    assert reason.startswith(f'{REASON_PREFIX}: actuator/charge refused') and PARAMETER in reason
    assert lines == [reason]


def test_a_parameter_write_is_refused_but_a_declaration_passes():
    protection = WriteProtection(True)
    declared = {'kp', 'mode'}.__contains__
    reason = protection.parameters_refusal(['kp', 'mode'], declared)
    assert reason.startswith(f'{REASON_PREFIX}: setting kp, mode refused'), reason
    assert protection.parameters_refusal(['a_new_one'], declared) == ''


def test_the_log_writes_one_line_a_second_and_counts_the_lines_it_left_out():
    lines: list[str] = []
    clock = FakeClock()
    log = RateLimitedLog(lines.append, period_s=1.0, clock=clock)
    for _ in range(200):
        log('refused: busy')
        clock.now_s += 0.002  # 200 in 0.4 s
    assert lines == ['refused: busy']
    clock.now_s += 0.7
    assert log('refused: busy')
    assert lines[1] == 'refused: busy (199 more not logged in the last 1.1 s)', lines
    assert log.count == 201 and log.last == 'refused: busy'
    assert not log('refused: busy')  # within the second of the last line


def node_classes():
    from positioner_bringup.recorder_node import BagRecorder
    from positioner_controller.controller_node import PositionerControllerNode
    from positioner_sim.actuator_sim_node import ActuatorSimNode

    return {
        'simulator': ActuatorSimNode,
        'controller': PositionerControllerNode,
        'recorder': BagRecorder,
    }


def build(kind: str, context, namespace: str, tmp_path, *ros_args: str):
    arguments = ['--ros-args', '-r', f'__ns:={namespace}', *ros_args]
    if kind == 'recorder':
        arguments += ['-p', f'output:={tmp_path / "bag"}']
    if kind == 'autotune':
        from positioner_autotune.autotune_node import AutotuneNode

        return AutotuneNode(context=context, cli_args=arguments)
    return node_classes()[kind](context=context, cli_args=arguments)


def values(node) -> dict[str, object]:
    """Every parameter of ``node`` and its value."""
    return {name: p.value for name, p in node.get_parameters_by_prefix('').items()}


def close(node) -> None:
    if hasattr(node, 'close'):
        node.close()
    node.destroy_node()


@pytest.mark.ros
@pytest.mark.parametrize('kind', ['simulator', 'controller', 'autotune', 'recorder'])
def test_a_protected_node_refuses_a_write_of_every_parameter_and_keeps_its_values(
    kind, context, namespace, tmp_path
):
    """On main every writable parameter of every node took any valid value from anyone."""
    node = build(kind, context, namespace, tmp_path, '-p', 'write_protect:=true')
    try:
        before = values(node)
        assert before[PARAMETER] is True
        for name, value in before.items():
            (result,) = node.set_parameters([Parameter(name, value=value)])
            assert not result.successful, name
            if node.describe_parameter(name).read_only:
                assert 'read-only' in result.reason, (name, result.reason)
            else:
                assert result.reason.startswith(f'{REASON_PREFIX}: setting {name} refused'), (
                    name,
                    result.reason,
                )
        assert not node.set_parameters_atomically([Parameter(PARAMETER, value=False)]).successful
        assert values(node) == before
    finally:
        close(node)


@pytest.mark.ros
@pytest.mark.parametrize('kind', ['simulator', 'controller', 'autotune', 'recorder'])
def test_use_sim_time_given_at_start_runs_the_node_on_ros_time_and_cannot_be_turned_off(
    kind, context, namespace, tmp_path
):
    node = build(
        kind, context, namespace, tmp_path, '-p', 'write_protect:=true', '-p', 'use_sim_time:=true'
    )
    try:
        assert node.get_clock().ros_time_is_active
        (result,) = node.set_parameters([Parameter('use_sim_time', value=False)])
        assert not result.successful and result.reason.startswith(REASON_PREFIX), result.reason
        assert node.get_clock().ros_time_is_active
    finally:
        close(node)


@pytest.mark.ros
def test_the_autotune_sampler_which_carries_its_clock_is_protected_with_it(
    context, namespace, tmp_path
):
    """Without it a peer could switch the autotune node's clock through its hidden sampler."""
    node = build('autotune', context, namespace, tmp_path, '-p', 'write_protect:=true')
    try:
        sampler = node._sampler
        assert sampler.get_parameter(PARAMETER).value is True
        (result,) = sampler.set_parameters([Parameter('use_sim_time', value=True)])
        assert not result.successful and result.reason.startswith(REASON_PREFIX), result.reason
        assert not node.get_clock().ros_time_is_active
    finally:
        close(node)


@pytest.mark.ros
def test_an_unprotected_node_still_takes_a_valid_write(context, namespace, tmp_path):
    node = build('controller', context, namespace, tmp_path)
    try:
        assert node.get_parameter(PARAMETER).value is False
        (result,) = node.set_parameters([Parameter('kp', value=5.0)])
        assert result.successful, result.reason
        assert node.controller.settings.kp == pytest.approx(5.0)
    finally:
        close(node)
