"""PolledSubscription: messages taken on demand, oldest first, with the transport's stamps."""

from __future__ import annotations

import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

from positioner_runtime.polled import PolledSubscription

QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)


def test_polled_messages_come_oldest_first_with_the_time_they_were_sent_and_received(
    context, namespace, wait
):
    node = rclpy.create_node('polled', namespace=namespace, context=context)
    subscription = PolledSubscription(node, Float64, 'numbers', QOS)
    publisher = node.create_publisher(Float64, 'numbers', QOS)
    try:
        assert subscription.topic == f'{namespace}/numbers'
        assert wait(lambda: publisher.get_subscription_count() == 1)
        before_ns = time.time_ns()
        for value in range(5):
            publisher.publish(Float64(data=float(value)))
        taken = []
        assert wait(
            lambda: taken.extend(iter(subscription.take_with_info, None)) or len(taken) == 5
        )
        after_ns = time.time_ns()
        assert [message.data for message, _ in taken] == [0.0, 1.0, 2.0, 3.0, 4.0]
        sent = [info['source_timestamp'] for _, info in taken]
        received = [info['received_timestamp'] for _, info in taken]
        assert sent == sorted(sent) and before_ns <= sent[0] and received[-1] <= after_ns
        assert all(s <= r for s, r in zip(sent, received))
        assert subscription.take() is None and subscription.take_all() == []
        publisher.publish(Float64(data=7.0))
        later = []
        assert wait(lambda: later.extend(subscription.take_all()) or later)
        assert [message.data for message in later] == [7.0]
    finally:
        subscription.destroy()
        node.destroy_node()
