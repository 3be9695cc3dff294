"""Sim time: each cell's nodes follow their own simulator's clock, ``<namespace>/clock``, never
another cell's; `receive_clock_on` drives a node's clock from a subscription on another node.

The autotune node spins on the multi-threaded executor, which 400 Hz of a clock sends into a storm
(a whole core, and lost samples in a process hosting a whole cell); its clock is fed by its
sampler's subscription on the events executor instead.
"""

from __future__ import annotations

import time

import pytest
from builtin_interfaces.msg import Time
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from positioner_runtime.names import AUTOTUNE_SAMPLER_NODE, CLOCK_TOPIC

pytestmark = pytest.mark.ros


def clock_readers(node, topic: str = '/clock') -> set[str]:
    return {info.node_name for info in node.get_subscriptions_info_by_topic(topic)}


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
    cell_clock = f'/sim_time_autotune/{CLOCK_TOPIC}'
    try:
        assert node.get_clock().ros_time_is_active
        assert wait(lambda: clock_readers(node, cell_clock) == {AUTOTUNE_SAMPLER_NODE}, 10.0), (
            clock_readers(node, cell_clock)
        )
        assert clock_readers(node) == set()  # the cell's clock, not /clock
    finally:
        node.destroy_node()


def test_the_simulator_publishes_its_cells_clock_and_nothing_on_the_global_clock(context, wait):
    from positioner_sim.actuator_sim_node import ActuatorSimNode

    sims = [
        ActuatorSimNode(
            context=context,
            namespace=namespace,
            parameter_overrides=[Parameter('publish_clock', value=True)],
        )
        for namespace in ('/clock_cell_a', '/clock_cell_b')
    ]
    try:
        assert sims[0].count_publishers(f'/clock_cell_a/{CLOCK_TOPIC}') == 1
        assert sims[0].count_publishers(f'/clock_cell_b/{CLOCK_TOPIC}') == 1
        assert sims[0].count_publishers('/clock') == 0
    finally:
        for sim in sims:
            sim.destroy_node()


def test_two_cells_on_sim_time_on_one_domain_each_follow_their_own_clock(context, spin, wait):
    """Two simulators started at different moments each count their time from 0: on one /clock,
    every follower took whichever came last, and its samples, stamped on the other clock, looked
    stale or forged. Each cell's controller and autotune follow their cell's clock only."""
    from rclpy.node import Node

    from positioner_autotune.autotune_node import AutotuneNode
    from positioner_controller.controller_node import PositionerControllerNode

    sim_time = [Parameter('use_sim_time', value=True)]
    controller = spin(
        PositionerControllerNode(context=context, namespace='/mix_a', parameter_overrides=sim_time)
    )
    autotune = AutotuneNode(context=context, namespace='/mix_a', parameter_overrides=sim_time)
    other = spin(
        PositionerControllerNode(context=context, namespace='/mix_b', parameter_overrides=sim_time)
    )
    publisher = Node('clocks', context=context)
    clocks = {
        sec: publisher.create_publisher(Clock, topic, 10)
        for sec, topic in ((100, '/mix_a/clock'), (5000, '/mix_b/clock'), (9000, '/clock'))
    }
    try:
        # both controllers and the autotune's sampler have subscribed a clock, whichever
        assert wait(lambda: sum(p.get_subscription_count() for p in clocks.values()) >= 3)
        followers = {'a': controller, 'autotune': autotune, 'b': other}
        seen: dict[str, set[int]] = {key: set() for key in followers}

        def tick() -> bool:
            for sec, clock in clocks.items():
                clock.publish(Clock(clock=Time(sec=sec)))
            for key, node in followers.items():
                seen[key].add(node.get_clock().now().nanoseconds // 10**9)
            return 100 in seen['a'] and 100 in seen['autotune'] and 5000 in seen['b']

        assert wait(tick, 10.0), seen
        for _ in range(50):  # and on: the other clocks keep coming, interleaved
            tick()
            time.sleep(0.005)
        assert seen['a'] <= {0, 100} and seen['autotune'] <= {0, 100}, seen
        assert seen['b'] <= {0, 5000}, seen
    finally:
        autotune.destroy_node()
        publisher.destroy_node()
