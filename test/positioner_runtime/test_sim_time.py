"""`receive_clock_on`: a node's sim-time clock driven by /clock on another node's executor.

The autotune node spins on the multi-threaded executor, which 400 Hz of /clock sends into a storm
(a whole core, and lost samples in a process hosting a whole cell); its clock is fed by its
sampler's subscription on the events executor instead.
"""

from __future__ import annotations

import pytest
from builtin_interfaces.msg import Time
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from positioner_runtime.names import AUTOTUNE_SAMPLER_NODE

pytestmark = pytest.mark.ros


def clock_readers(node) -> set[str]:
    return {info.node_name for info in node.get_subscriptions_info_by_topic('/clock')}


def test_the_clock_follows_sim_time_through_the_carrier_and_use_sim_time_still_switches_it(
    context, spin, wait
):
    from rclpy.node import Node

    from positioner_runtime.node_main import receive_clock_on

    node = spin(
        Node(
            'clocked', context=context, parameter_overrides=[Parameter('use_sim_time', value=True)]
        ),
        'multi',
    )
    carrier = spin(Node('_clocked_carrier', context=context))
    publisher = Node('clock_source', context=context)
    clock = publisher.create_publisher(Clock, '/clock', 10)
    try:
        receive_clock_on(node, carrier)
        assert wait(lambda: clock_readers(publisher) == {'_clocked_carrier'}, 10.0), clock_readers(
            publisher
        )

        def follows(sec: int) -> bool:
            clock.publish(Clock(clock=Time(sec=sec, nanosec=250_000_000)))
            return node.get_clock().now().nanoseconds == sec * 10**9 + 250_000_000

        assert wait(lambda: follows(123), 10.0), node.get_clock().now()
        assert node.get_parameter('use_sim_time').value is True

        assert node.set_parameters([Parameter('use_sim_time', value=False)])[0].successful
        assert not node.get_clock().ros_time_is_active
        assert wait(lambda: clock_readers(publisher) == set(), 10.0), clock_readers(publisher)
        assert node.get_clock().now().nanoseconds > 10**18  # system time since 2001

        assert node.set_parameters([Parameter('use_sim_time', value=True)])[0].successful
        assert wait(lambda: follows(456), 10.0), node.get_clock().now()
        assert clock_readers(publisher) == {'_clocked_carrier'}
    finally:
        publisher.destroy_node()


def test_the_autotune_node_on_sim_time_takes_its_clock_from_its_hidden_sampler(context, wait):
    from positioner_autotune.autotune_node import AutotuneNode

    node = AutotuneNode(
        context=context,
        namespace='/sim_time_autotune',
        parameter_overrides=[Parameter('use_sim_time', value=True)],
    )
    try:
        assert node.get_clock().ros_time_is_active
        assert wait(lambda: clock_readers(node) == {AUTOTUNE_SAMPLER_NODE}, 10.0), clock_readers(
            node
        )
    finally:
        node.destroy_node()
