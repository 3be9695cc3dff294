"""The generated positioner_msgs types work end to end in rclpy: topic, service and action."""

from __future__ import annotations

import threading
import time

import pytest
import rclpy
from rclpy.action import ActionClient, ActionServer, CancelResponse
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from polling import wait_for

from actions import in_executor, send_goal
from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_msgs.srv import Autotune

pytestmark = pytest.mark.ros


@pytest.fixture
def graph():
    """Two nodes spinning in background executors; yields (server_node, client_node).

    The server on a multi-threaded executor (an action's execute callback blocks while a cancel
    comes in), the client on a single-threaded one, so that its action calls, made in its
    executor's thread (``actions.in_executor``), never race its responses."""
    context = rclpy.Context()
    rclpy.init(context=context)
    server = rclpy.create_node('msgs_server', namespace='msgs_test', context=context)
    client = rclpy.create_node('msgs_client', namespace='msgs_test', context=context)
    executors = (
        MultiThreadedExecutor(num_threads=4, context=context),
        SingleThreadedExecutor(context=context),
    )
    threads = []
    for executor, node in zip(executors, (server, client)):
        executor.add_node(node)
        threads.append(threading.Thread(target=executor.spin, daemon=True))
        threads[-1].start()
    yield server, client
    for executor, thread in zip(executors, threads):
        executor.shutdown()
        thread.join(timeout=5)  # before anything it spins is destroyed under it
    server.destroy_node()
    client.destroy_node()
    rclpy.shutdown(context=context)


def test_actuator_state_is_published_and_received_with_every_field(graph):
    server, client = graph
    received: list[ActuatorState] = []
    client.create_subscription(
        ActuatorState, 'actuator/state', received.append, qos_profile_sensor_data
    )
    publisher = server.create_publisher(ActuatorState, 'actuator/state', qos_profile_sensor_data)
    sent = ActuatorState(
        travel_mm=12.5,
        chamber_pressure_kpa=143.0,
        supply_pressure_kpa=400.0,
        drive=-0.25,
        drive_source=ActuatorState.HOLD,
    )
    sent.header.frame_id = 'stem'

    assert wait_for(lambda: (publisher.publish(sent), bool(received))[1])
    got = received[0]
    assert (got.travel_mm, got.chamber_pressure_kpa, got.supply_pressure_kpa, got.drive) == (
        12.5,
        143.0,
        400.0,
        -0.25,
    )
    assert got.drive_source == ActuatorState.HOLD == 3
    assert got.header.frame_id == 'stem'
    assert (ActuatorState.CONTROLLER, ActuatorState.CHARGE, ActuatorState.DISCHARGE) == (0, 1, 2)
    assert (PositionerStatus.AUTO, PositionerStatus.MANUAL, PositionerStatus.OUT_OF_SERVICE) == (
        0,
        1,
        2,
    )


def test_autotune_service_round_trips_request_and_response(graph):
    server, client = graph
    seen: list[Autotune.Request] = []

    def serve(request: Autotune.Request, response: Autotune.Response) -> Autotune.Response:
        seen.append(request)
        response.success = True
        response.message = 'identified'
        response.t_up_s, response.t_down_s, response.kp = 2.4, 5.13, 9.6
        return response

    server.create_service(Autotune, 'autotune', serve)
    caller = client.create_client(Autotune, 'autotune')
    assert caller.wait_for_service(timeout_sec=10.0)
    future = caller.call_async(Autotune.Request(apply=False, basis='down'))
    assert wait_for(future.done)
    response = future.result()
    assert seen[0].basis == 'down' and seen[0].apply is False
    assert response.success and response.message == 'identified'
    assert (response.t_up_s, response.t_down_s, response.kp) == (2.4, 5.13, 9.6)


def test_autotune_action_sends_feedback_returns_result_and_can_be_cancelled(graph):
    server, client = graph
    release = threading.Event()

    def execute(goal_handle):
        for step in (1, 2):
            goal_handle.publish_feedback(
                AutotuneAction.Feedback(step=step, step_name=f'step {step}', elapsed_s=0.1 * step)
            )
            time.sleep(0.05)
        if goal_handle.request.basis == 'wait':
            while not goal_handle.is_cancel_requested and not release.wait(0.01):
                pass
            goal_handle.canceled()
            return AutotuneAction.Result(success=False, message='cancelled')
        goal_handle.succeed()
        return AutotuneAction.Result(success=True, message='done', tr_s=15.2)

    ActionServer(
        server,
        AutotuneAction,
        'autotune',
        execute_callback=execute,
        cancel_callback=lambda _goal: CancelResponse.ACCEPT,
    )
    action = ActionClient(client, AutotuneAction, 'autotune')
    assert action.wait_for_server(timeout_sec=10.0)

    feedback: list[AutotuneAction.Feedback] = []
    goal_future = send_goal(
        client,
        action,
        AutotuneAction.Goal(apply=True, basis='both'),
        feedback_callback=lambda msg: feedback.append(msg.feedback),
    )
    assert wait_for(goal_future.done)
    result_future = in_executor(client, goal_future.result().get_result_async)
    assert wait_for(result_future.done)
    assert result_future.result().result.success and result_future.result().result.tr_s == 15.2
    assert wait_for(lambda: len(feedback) == 2)
    assert [f.step for f in feedback] == [1, 2]

    goal_future = send_goal(client, action, AutotuneAction.Goal(basis='wait'))
    assert wait_for(goal_future.done)
    handle = goal_future.result()
    cancel_future = in_executor(client, handle.cancel_goal_async)
    assert wait_for(cancel_future.done)
    assert len(cancel_future.result().goals_canceling) == 1
    result_future = in_executor(client, handle.get_result_async)
    assert wait_for(result_future.done)
    assert result_future.result().result.message == 'cancelled'
