"""An identification that lost readings, or whose every step-7 charge came late, is run again, up
to readings_retries times, and never becomes a result; any other failure fails at once. The node's
own retry loop, with the live run replaced by a scripted one (a host overloaded for a moment cannot
be made on demand)."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.parameter import Parameter

from positioner_autotune.autotune_node import DEFAULT_READINGS_RETRIES, AutotuneNode
from positioner_autotune.errors import FailureReason
from positioner_autotune.identification import IdentificationError, IdentificationResult

pytestmark = pytest.mark.ros

RESULT = IdentificationResult(
    x1_mm=0.6, x2_mm=19.4, t_up_s=0.11, t_down_s=0.12, duration_s=9.0, step_durations_s=()
)


@pytest.fixture
def node():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = AutotuneNode(context=context)
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def scripted(node, failures: list[FailureReason]) -> list[int]:
    """Make the node's live run fail with ``failures`` in turn, then succeed; the runs made."""
    runs: list[int] = []

    def run(_feedback, _cancelled, _method):
        runs.append(len(runs) + 1)
        if len(runs) <= len(failures):
            raise IdentificationError(failures[len(runs) - 1], f'run {len(runs)}')
        return RESULT

    node._identify = run
    return runs


def test_runs_that_lost_readings_are_run_again_and_the_next_whole_one_is_the_result(node):
    runs = scripted(node, [FailureReason.READINGS_LOST] * DEFAULT_READINGS_RETRIES)
    result, repeats = node._identify_vouched(None, lambda: False, 'full')
    assert result is RESULT and repeats == DEFAULT_READINGS_RETRIES
    assert runs == list(range(1, DEFAULT_READINGS_RETRIES + 2))


@pytest.mark.parametrize('reason', [FailureReason.READINGS_LOST, FailureReason.CHARGE_LATE])
def test_one_run_more_than_the_retries_fails_with_the_last_runs_reason(node, reason):
    runs = scripted(node, [reason] * (DEFAULT_READINGS_RETRIES + 1))
    with pytest.raises(IdentificationError) as failed:
        node._identify_vouched(None, lambda: False, 'full')
    assert failed.value.reason == reason
    assert len(runs) == DEFAULT_READINGS_RETRIES + 1


def test_no_retries_fails_at_the_first_lost_readings(node):
    node.set_parameters([Parameter('readings_retries', value=0)])
    runs = scripted(node, [FailureReason.READINGS_LOST])
    with pytest.raises(IdentificationError):
        node._identify_vouched(None, lambda: False, 'full')
    assert runs == [1]


def test_runs_whose_every_charge_came_late_are_run_again_like_lost_readings(node):
    runs = scripted(node, [FailureReason.CHARGE_LATE, FailureReason.READINGS_LOST])
    result, repeats = node._identify_vouched(None, lambda: False, 'full')
    assert result is RESULT and repeats == 2 and runs == [1, 2, 3]


@pytest.mark.parametrize('reason', [FailureReason.SUPPLY_LOST, FailureReason.NO_MOTION])
def test_any_other_failure_is_not_run_again(node, reason):
    runs = scripted(node, [reason])
    with pytest.raises(IdentificationError) as failed:
        node._identify_vouched(None, lambda: False, 'full')
    assert failed.value.reason == reason and runs == [1]


def test_a_cancelled_request_is_not_run_again(node):
    runs = scripted(node, [FailureReason.READINGS_LOST])
    with pytest.raises(IdentificationError):
        node._identify_vouched(None, lambda: True, 'full')
    assert runs == [1]


def test_readings_retries_out_of_range_is_refused_and_the_old_value_kept(node):
    (result,) = node.set_parameters([Parameter('readings_retries', value=99)])
    assert not result.successful
    assert node.get_parameter('readings_retries').value == DEFAULT_READINGS_RETRIES
