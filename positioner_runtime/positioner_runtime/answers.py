"""Service and action answers that ROS 2 may drop, and how the project's clients get them anyway.

A server that has just discovered a client can answer before its response writer has matched the
client's reader; the middleware then drops the answer (the server logs "failed to send response
(timeout)") and the client waits for nothing. Seen on clean clones both ways: a controller's
get_parameters answer to the autotune (an autotune failed 'controller not reachable') and an
autotune's acceptance of a fleet's goal (the goal ran; the fleet reported it unanswered).

Idempotent requests are sent again (`call_resending`). A goal is not: a second one would be a
second experiment. `send_goal_async` instead asks the server what became of the goal's ID.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable

#: How long a request waits for its answer before it is sent again, or a goal's fate is asked.
RESEND_S = 0.5
#: How long a goal may stay unanswered, its fate asked each RESEND_S, before it counts as lost.
GOAL_ANSWER_TIMEOUT_S = 10.0


class NotAnswered(Exception):
    """A request, or a goal, that no answer reached within its timeout; the message names it."""


def call_resending(client, request, timeout_s: float):
    """Call an idempotent service from a thread that does not spin the client's node, sending the
    request again every RESEND_S while it is unanswered; the answer, or NotAnswered at
    ``timeout_s``. Requests still pending at the end are dropped from the client."""
    deadline = time.monotonic() + timeout_s
    answered = threading.Event()
    futures = []
    try:
        while not answered.is_set():
            remaining_s = deadline - time.monotonic()
            if remaining_s <= 0.0:
                raise NotAnswered(
                    f'service {client.srv_name} did not answer within {timeout_s:g} s'
                )
            futures.append(client.call_async(request))
            futures[-1].add_done_callback(lambda _f: answered.set())
            answered.wait(min(RESEND_S, remaining_s))
        return next(future.result() for future in futures if future.done())
    finally:
        for future in futures:
            if not future.done():
                client.remove_pending_request(future)


class GoalSender:
    """An action client whose goals survive a lost answer: ``client`` for ``server_is_ready``
    and the like, ``send_goal_async`` for goals.

    A goal is not sent twice. While it is unanswered, the server is asked each RESEND_S for the
    result of the goal's ID, through a plain client of the action's get_result service (an
    idempotent request; rclpy's ActionClient would drop the goal's feedback callback at its
    answer): the server answers at once with STATUS_UNKNOWN for an ID it does not hold, and at
    the goal's end for one it accepted. That client is made at the first goal left unanswered
    RESEND_S, and kept: an idle client costs a node with many cells (the HMI) its share of CPU.
    """

    def __init__(self, node, action_type, name: str) -> None:
        from rclpy.action import ActionClient

        self._node, self._action_type, self._name = node, action_type, name
        self.client = ActionClient(node, action_type, name)
        self._get_result = None

    def send_goal_async(
        self,
        goal,
        feedback_callback: Callable[[object], None] | None = None,
        *,
        timeout_s: float = GOAL_ANSWER_TIMEOUT_S,
    ):
        """``ActionClient.send_goal_async(goal, feedback_callback)``, answered even when the
        middleware drops the goal's answer.

        The future holds a ``ClientGoalHandle`` as rclpy's does. Without the server's answer, the
        goal counts as accepted at its first feedback or at a get_result answer other than
        STATUS_UNKNOWN; the handle is then made for its ID: its ``get_result_async`` and
        ``cancel_goal_async`` work as usual, its ``status`` is not followed. With neither within
        ``timeout_s``, the future's exception is NotAnswered.

        Call it from the thread that spins the node (rclpy registers a goal after sending it,
        ros2/rclpy#1123); the asking runs on a steady timer of the node, destroyed when the
        future is done.
        """
        from action_msgs.msg import GoalStatus
        from rclpy.action.client import ClientGoalHandle
        from rclpy.clock import Clock, ClockType
        from rclpy.task import Future
        from unique_identifier_msgs.msg import UUID

        goal_id = UUID(uuid=list(uuid.uuid4().bytes))
        answer = Future(executor=self._node.executor)
        lock = threading.Lock()
        asked: list = []
        sent_s = time.monotonic()

        def settle(handle=None, error: Exception | None = None) -> None:
            with lock:
                if answer.done():
                    return
                if error is None:
                    answer.set_result(handle)
                else:
                    answer.set_exception(error)

        def settle_accepted() -> None:
            response = self._action_type.Impl.SendGoalService.Response(accepted=True)
            settle(ClientGoalHandle(self.client, goal_id, response))

        def on_feedback(msg) -> None:
            settle_accepted()
            if feedback_callback is not None:
                feedback_callback(msg)

        def on_asked(future) -> None:
            if not future.cancelled() and future.result().status != GoalStatus.STATUS_UNKNOWN:
                settle_accepted()

        def ask() -> None:
            if answer.done():
                return
            if time.monotonic() - sent_s >= timeout_s:
                settle(error=NotAnswered(f'not answered within {timeout_s:g} s'))
                return
            if self._get_result is None:  # its first requests may go before it is matched
                self._get_result = self._node.create_client(
                    self._action_type.Impl.GetResultService, f'{self._name}/_action/get_result'
                )
            request = self._action_type.Impl.GetResultService.Request(goal_id=goal_id)
            asked.append(self._get_result.call_async(request))
            asked[-1].add_done_callback(on_asked)

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        timer = self._node.create_timer(RESEND_S, ask, clock=steady)
        sent = self.client.send_goal_async(goal, feedback_callback=on_feedback, goal_uuid=goal_id)
        sent.add_done_callback(lambda future: settle(future.result()))

        def finished(_answer) -> None:
            self._node.destroy_timer(timer)
            for future in asked:
                if not future.done():
                    self._get_result.remove_pending_request(future)

        answer.add_done_callback(finished)
        return answer

    def destroy(self) -> None:
        self.client.destroy()
        if self._get_result is not None:
            self._node.destroy_client(self._get_result)
