"""A goal whose answer the middleware drops is still answered (`answers.GoalSender`).

The drop is made where a lost answer shows: the client's action waitable never hands the goal's
answer on, as when the server's response writer had not matched the client's reader yet ("failed
to send response (timeout)"; a fleet's goal was so reported unanswered while its autotune ran).
"""

from __future__ import annotations

import threading
import time
import uuid

import pytest
import rclpy
from action_msgs.msg import GoalStatus
from actions import in_executor
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup

from positioner_msgs.action import Autotune
from positioner_runtime.answers import RESEND_S, GoalSender, NotAnswered

pytestmark = pytest.mark.ros

ACTION = 'stand_in_autotune'


class StandIn:
    """An autotune action server: it takes ``decision`` (or, ``decide`` held, decides nothing),
    sends ``feedback_count`` feedbacks and ends with the message 'done' once ``finish`` is set."""

    def __init__(self, spin, context, namespace: str, *, feedback_count: int) -> None:
        self.finish, self.decide, self.goals = threading.Event(), threading.Event(), []
        self.decide.set()
        self.decision = GoalResponse.ACCEPT
        node = spin(
            rclpy.create_node(f'stand_in_{uuid.uuid4().hex[:6]}', context=context), 'multi'
        )
        self._feedback_count = feedback_count
        ActionServer(
            node,
            Autotune,
            f'{namespace}/{ACTION}',
            execute_callback=self._execute,
            goal_callback=self._goal,
            callback_group=ReentrantCallbackGroup(),
        )

    def _goal(self, goal) -> GoalResponse:
        self.goals.append(goal)
        self.decide.wait(30.0)
        return self.decision

    def _execute(self, goal_handle) -> Autotune.Result:
        for step in range(1, self._feedback_count + 1):
            goal_handle.publish_feedback(Autotune.Feedback(step=step, step_name='stand-in'))
        self.finish.wait(30.0)
        goal_handle.succeed()
        return Autotune.Result(success=True, message='done')


def goal_answers_dropped(client) -> list:
    """Make ``client`` (an ActionClient) lose every goal answer it receives; the dropped ones."""
    dropped, execute = [], client.execute

    async def without_goal_answers(taken_data):
        if 'goal' in taken_data:
            dropped.append(taken_data.pop('goal'))
        await execute(taken_data)

    client.execute = without_goal_answers
    return dropped


@pytest.fixture
def sender(probe, namespace):
    sender = GoalSender(probe, Autotune, f'{namespace}/{ACTION}')
    yield sender
    sender.destroy()


@pytest.mark.parametrize('feedback_count', [1, 0], ids=['by its feedback', 'by its result'])
def test_a_goal_whose_answer_is_lost_is_known_accepted_and_gives_its_result(
    probe, namespace, spin, wait, sender, feedback_count
):
    server = StandIn(spin, probe.context, namespace, feedback_count=feedback_count)
    if feedback_count == 0:
        server.finish.set()  # no feedback: only the result tells that the goal was accepted
    assert wait(sender.client.server_is_ready, 20.0)
    dropped = goal_answers_dropped(sender.client)
    feedback: list = []
    plain = in_executor(probe, lambda: sender.client.send_goal_async(Autotune.Goal()))
    answered = in_executor(
        probe, lambda: sender.send_goal_async(Autotune.Goal(), feedback_callback=feedback.append)
    )
    assert wait(answered.done, 20.0)
    handle = answered.result()
    assert handle.accepted
    assert handle.stamp.sec == 0  # not the server's answer: that one is lost
    assert wait(lambda: len(server.goals) == 2 and len(dropped) == 2, 20.0)
    assert not plain.done()  # rclpy's own send waits for the lost answer for ever
    server.finish.set()
    result = in_executor(probe, handle.get_result_async)
    assert wait(result.done, 20.0)
    assert result.result().status == GoalStatus.STATUS_SUCCEEDED
    assert result.result().result.message == 'done'
    if feedback_count:
        assert [msg.feedback.step for msg in feedback] == [1]  # reached the caller's callback


def test_a_goal_answered_as_usual_is_answered_by_its_own_answer(
    probe, namespace, spin, wait, sender
):
    server = StandIn(spin, probe.context, namespace, feedback_count=0)
    assert wait(sender.client.server_is_ready, 20.0)
    answered = in_executor(probe, lambda: sender.send_goal_async(Autotune.Goal()))
    assert wait(answered.done, 20.0)
    handle = answered.result()
    assert handle.accepted
    assert handle.stamp.sec > 0  # the server's own answer, stamped with the goal's acceptance
    server.finish.set()
    result = in_executor(probe, handle.get_result_async)
    assert wait(result.done, 20.0)
    assert result.result().result.message == 'done'


def test_a_goal_no_server_takes_up_fails_at_the_timeout(probe, namespace, spin, wait, sender):
    server = StandIn(spin, probe.context, namespace, feedback_count=1)
    server.decide.clear()  # the goal is received but neither accepted nor rejected
    assert wait(sender.client.server_is_ready, 20.0)
    timeout_s = 4 * RESEND_S
    started = time.monotonic()
    answered = in_executor(
        probe, lambda: sender.send_goal_async(Autotune.Goal(), timeout_s=timeout_s)
    )
    try:
        assert wait(answered.done, 20.0)
        took_s = time.monotonic() - started
    finally:
        server.decision = GoalResponse.REJECT  # late, and nothing runs after the test
        server.decide.set()
    with pytest.raises(NotAnswered, match=f'not answered within {timeout_s:g} s'):
        answered.result()
    assert timeout_s <= took_s < timeout_s + 5.0, took_s
    assert len(server.goals) == 1  # the goal was not sent twice
