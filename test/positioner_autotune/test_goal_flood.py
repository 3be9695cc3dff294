"""A burst of autotune goals and requests while one autotune runs: each refused at once with a
reason, the running one unaffected, the log a line a second.

On main every goal was accepted, each took an executor thread to be refused inside its run, and
each refusal was a warning of its own: 200 goals, 200 lines within seconds.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Callable

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionClient

from actions import in_executor, send_goal
from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.srv import Autotune, Signature
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    SIGNATURE_SERVICE,
)
from positioner_runtime.processes import stop_processes

pytestmark = pytest.mark.ros

GOALS = 200
REQUESTS = 10  # of each service
#: Requests in flight at once: a service's request queue is 10 deep (rmw's default keep-last), and
#: a request beyond it is dropped by the middleware before the node sees it; a flood this deep
#: reaches the node as fast as it answers.
IN_FLIGHT = 8
BUSY = 'refused: an autotune or a signature test is already running in this cell'
#: rclpy's console line: ``[WARN] [<seconds since the epoch>] [<logger>]: <message>``.
LOG_LINE = re.compile(r'^\[WARN\] \[(\d+\.\d+)\] \[[^\]]*\]: (.*)$')


def burst(send: Callable[[], object], count: int, timeout_s: float = 60.0) -> tuple[list, float]:
    """``count`` calls of ``send`` (each a future), IN_FLIGHT at a time, as fast as they are
    answered; the futures, and the calls answered per second."""
    futures: list = []
    started = time.monotonic()
    deadline = started + timeout_s
    while not (len(futures) == count and all(f.done() for f in futures)):
        assert time.monotonic() < deadline, f'{sum(f.done() for f in futures)} of {count} answered'
        if len(futures) < count and sum(not f.done() for f in futures) < IN_FLIGHT:
            futures.append(send())
        else:
            time.sleep(0.001)
    return futures, count / (time.monotonic() - started)


def test_goals_beyond_the_running_one_are_refused_at_once_and_logged_once_a_second(
    probe, namespace, services, wait, tmp_path
):
    log = tmp_path / 'cell.txt'
    with log.open('w') as output:
        cell = subprocess.Popen(
            [sys.executable, '-m', 'positioner_bringup.cli', 'cell', '-n', namespace],
            stdout=output,
            stderr=subprocess.STDOUT,
        )
    try:
        calls = services(probe, namespace, available_s=30.0)
        statuses = []
        probe.create_subscription(
            DiagnosticArray,
            DIAGNOSTICS_TOPIC,
            lambda msg: statuses.extend(
                s for s in msg.status if s.hardware_id == f'{namespace}/{AUTOTUNE_NODE}'
            ),
            10,
        )
        action = ActionClient(probe, AutotuneAction, f'{namespace}/{AUTOTUNE}')
        assert action.wait_for_server(timeout_sec=30.0)
        assert wait(lambda: len(calls.get_parameters(CONTROLLER_NODE, 'mode')) == 1, 30.0)
        feedback = []
        # The quick method on the default actuator (R1-400 Polna, the slowest): about 20 s, long
        # enough for the burst, short enough that an overloaded host seldom starves its samples.
        running = send_goal(
            probe,
            action,
            AutotuneAction.Goal(apply=True, method='quick'),
            feedback_callback=feedback.append,
        )
        assert wait(running.done, 20.0) and running.result().accepted
        assert wait(lambda: feedback, 20.0), 'the autotune did not start'
        result = in_executor(probe, running.result().get_result_async)

        autotune = probe.create_client(Autotune, f'{namespace}/{AUTOTUNE}')
        signature = probe.create_client(Signature, f'{namespace}/{SIGNATURE_SERVICE}')
        assert autotune.wait_for_service(timeout_sec=10.0)
        assert signature.wait_for_service(timeout_sec=10.0)
        goals, goals_per_s = burst(
            lambda: send_goal(probe, action, AutotuneAction.Goal(apply=True)), GOALS
        )
        requests = burst(lambda: autotune.call_async(Autotune.Request(apply=True)), REQUESTS)[0]
        requests += burst(lambda: signature.call_async(Signature.Request()), REQUESTS)[0]
        assert not result.done(), 'the autotune ended before the burst was answered'
        print(f'{GOALS} goals refused at {goals_per_s:.0f} goals/s')
        accepted = sum(f.result().accepted for f in goals)
        assert accepted == 0, f'{accepted} of {GOALS} goals accepted'
        for request in requests:
            response = request.result()
            assert not response.success and response.message == BUSY, response.message

        assert wait(result.done, 180.0), 'the running autotune did not finish'
        outcome = result.result().result
        assert outcome.success, outcome.message
        assert calls.get_parameters(CONTROLLER_NODE, 'kp') == [pytest.approx(outcome.kp)]
        assert wait(
            lambda: statuses and values_of(statuses[-1])['refusals'] == str(GOALS + 2 * REQUESTS),
            10.0,
        ), statuses[-1:]
        assert values_of(statuses[-1])['last_refusal'] == BUSY
    finally:
        stop_processes([cell], timeout_s=20.0)

    stamps_s = [
        float(match[1])
        for match in map(LOG_LINE.match, log.read_text().splitlines())
        if match and match[2].startswith(BUSY)
    ]
    assert stamps_s, log.read_text()[-3000:]
    # A line a second by the node's monotonic clock; its log stamps are the system clock's, taken
    # when the line is written, which a loaded machine may delay: at most two in any second.
    assert len(stamps_s) <= 2 + (stamps_s[-1] - stamps_s[0]), stamps_s
    assert all(sum(t <= u < t + 1.0 for u in stamps_s) <= 2 for t in stamps_s), stamps_s
