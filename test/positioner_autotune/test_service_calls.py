"""The autotune's calls to the controller and the actuator survive a lost answer.

A server that has just discovered a client may answer before its response writer has matched the
client's reader; the middleware then drops the answer. The autotune sends such a call again every
RESEND_S while it is unanswered (its services are idempotent), within service_timeout_s.
"""

from __future__ import annotations

import threading
import time
import uuid

import pytest
import rclpy
from rcl_interfaces.srv import GetParameters
from rclpy.callback_groups import ReentrantCallbackGroup

from positioner_autotune.autotune_node import AutotuneNode
from positioner_autotune.errors import AutotuneNodeError
from positioner_runtime.answers import RESEND_S
from positioner_runtime.names import CONTROLLER_NODE

pytestmark = pytest.mark.ros


@pytest.fixture
def autotune(probe, namespace, spin):
    """An autotune node in this process, on the multi-threaded executor it runs on."""
    return spin(AutotuneNode(namespace=namespace, context=probe.context), 'multi')


def controller_parameters(spin, context, namespace: str, answer_from: int):
    """A stand-in for the controller's get_parameters that never answers the requests before the
    ``answer_from``-th (as if their answers were lost), on a multi-threaded executor so that a
    held request does not hold the next; the requests it got, and its release."""
    server = spin(rclpy.create_node(f'fake_{uuid.uuid4().hex[:6]}', context=context), 'multi')
    requests: list[GetParameters.Request] = []
    release = threading.Event()

    def serve(request, response):
        requests.append(request)
        if len(requests) < answer_from:
            release.wait(30.0)  # the answer comes too late for anyone
        return response

    server.create_service(
        GetParameters,
        f'{namespace}/{CONTROLLER_NODE}/get_parameters',
        serve,
        callback_group=ReentrantCallbackGroup(),
    )
    return requests, release


def test_a_call_whose_first_answer_is_lost_is_sent_again_and_answered(
    autotune, probe, namespace, spin
):
    requests, release = controller_parameters(spin, probe.context, namespace, answer_from=2)
    try:
        started = time.monotonic()
        response = autotune._call(autotune._get_params, GetParameters.Request(names=['kp']))
        took_s = time.monotonic() - started
    finally:
        release.set()
    assert isinstance(response, GetParameters.Response)
    assert len(requests) == 2, requests
    assert RESEND_S <= took_s < autotune.get_parameter('service_timeout_s').value, took_s


def test_a_call_never_answered_fails_at_the_timeout_naming_the_service(
    autotune, probe, namespace, spin
):
    requests, release = controller_parameters(spin, probe.context, namespace, answer_from=1000)
    try:
        started = time.monotonic()
        with pytest.raises(AutotuneNodeError, match='get_parameters did not answer within 2 s'):
            autotune._call(autotune._get_params, GetParameters.Request(names=['kp']))
        took_s = time.monotonic() - started
    finally:
        release.set()
    timeout_s = autotune.get_parameter('service_timeout_s').value
    assert timeout_s <= took_s < timeout_s + 1.0, took_s
    assert 2 <= len(requests) <= timeout_s / RESEND_S + 1, requests  # resent, and bounded
