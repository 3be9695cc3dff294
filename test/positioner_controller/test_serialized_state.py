"""The controller reads actuator/state as CDR bytes (positioner_runtime.cdr): samples from any
writer, rclpy's typed or the simulator's bytes, drive the loop alike, and bytes on the topic that
are no ActuatorState are refused and counted while the loop runs on."""

from __future__ import annotations

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Float64

from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.cdr import StateEncoder
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    STATE_TOPIC,
    STATUS_TOPIC,
)

pytestmark = pytest.mark.ros

RATE_HZ = 400.0


def test_serialized_and_typed_states_drive_the_loop_and_garbage_is_refused_and_counted(
    launch, fast_probe, namespace, wait
):
    launch('positioner_controller', 'positioner_controller', namespace=namespace)
    probe, clock = fast_probe, fast_probe.get_clock()
    publisher = probe.create_publisher(
        ActuatorState, f'{namespace}/{STATE_TOPIC}', qos_profile_sensor_data
    )
    drives, statuses, loops = [], [], []
    probe.create_subscription(
        Float64, f'{namespace}/{DRIVE_TOPIC}', drives.append, qos_profile_sensor_data
    )
    probe.create_subscription(PositionerStatus, f'{namespace}/{STATUS_TOPIC}', statuses.append, 10)
    probe.create_subscription(
        DiagnosticArray,
        DIAGNOSTICS_TOPIC,
        lambda msg: loops.extend(
            values_of(s)
            for s in msg.status
            if s.name == f'{namespace}/{CONTROLLER_NODE}: control loop'
        ),
        10,
    )
    encoder = StateEncoder()
    feed = {'kind': 'typed', 'travel_mm': 5.0}

    def publish() -> None:
        now_ns = clock.now().nanoseconds
        sec, nanosec = divmod(now_ns, 10**9)
        if feed['kind'] == 'typed':
            msg = ActuatorState(travel_mm=feed['travel_mm'])
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            publisher.publish(msg)
        else:
            publisher.publish(encoder.encode(sec, nanosec, feed['travel_mm'], 0.0, 0.0, 0.0, 0))
            if feed['kind'] == 'with garbage':
                publisher.publish(b'\x00\x01\x00\x00\x07')  # no ActuatorState: 5 bytes

    probe.create_timer(1.0 / RATE_HZ, publish)
    assert wait(lambda: statuses and not statuses[-1].stale_input, 20.0), 'controller not up'
    assert wait(lambda: abs(statuses[-1].travel_pct - 25.0) < 1e-6)  # 5 mm of 0..20 mm
    feed.update(kind='serialized', travel_mm=15.0)
    assert wait(lambda: abs(statuses[-1].travel_pct - 75.0) < 1e-6)
    feed['kind'] = 'with garbage'
    assert wait(lambda: any(int(loop['rejected_states']) > 0 for loop in loops), 15.0)
    drives.clear()
    assert wait(lambda: len(drives) > 100)  # the loop runs on beside the garbage
    assert not statuses[-1].stale_input and abs(statuses[-1].travel_pct - 75.0) < 1e-6
