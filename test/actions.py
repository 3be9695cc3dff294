"""Action calls of a test whose node spins in another thread (the ``probe`` fixture).

rclpy 7.1.6's ``ActionClient`` sends a goal, result or cancel request first and registers it
afterwards (ros2/rclpy#1123, fixed after 7.1.6): a response the executor's thread takes in
between is dropped ("Ignoring unexpected goal response. There may be more than one action
server") and the request's future never completes. Seen in the suite: one of 200 goals, on a
quiet machine. Made from the executor's own thread, the request is registered before any response
can be taken; :func:`in_executor` does that and hands the future's outcome back.
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.node import Node
from rclpy.task import Future


def in_executor(node: Node, request: Callable[[], Future]) -> Future:
    """Call ``request`` (an ActionClient's or a GoalSender's ``send_goal_async``, or a goal
    handle's ``get_result_async`` or ``cancel_goal_async``) in the thread that spins ``node``; a
    future done with its result, or its exception."""
    outcome = Future()

    def send() -> None:
        try:
            sent = request()
        except Exception as err:  # the test sees it in the outcome, not lost in a task
            outcome.set_exception(err)
            return

        def hand_over(done: Future) -> None:
            error = done.exception()
            if error is None:
                outcome.set_result(done.result())
            else:
                outcome.set_exception(error)

        sent.add_done_callback(hand_over)

    node.executor.create_task(send)
    return outcome


def send_goal(node: Node, action, goal, **options) -> Future:
    """``action.send_goal_async(goal, **options)`` from ``node``'s executor thread."""
    return in_executor(node, lambda: action.send_goal_async(goal, **options))
