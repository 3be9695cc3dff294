"""spin_until_stopped on the events executor: every callback runs, the loop itself wakes only to
look at its stop request (not once per callback), and a stop is honoured within its poll period
however busy the executor is."""

from __future__ import annotations

import threading
import time

import rclpy

from positioner_runtime.node_main import EXECUTORS, STOP_POLL_S, spin_until_stopped


class CountingStop:
    """A stop request that counts how often the spin loop asks it."""

    def __init__(self) -> None:
        self.asked = 0
        self.requested = False

    def is_set(self) -> bool:
        self.asked += 1
        return self.requested


def test_a_busy_events_executor_runs_every_callback_and_looks_at_its_stop_request_seldom(
    context, wait
):
    node = rclpy.create_node('spin_loop', context=context)
    calls = []
    node.create_timer(0.0025, lambda: calls.append(time.monotonic()))  # 400 Hz
    executor = EXECUTORS['events'](context)
    executor.add_node(node)
    stop = CountingStop()
    spinner = threading.Thread(target=spin_until_stopped, args=(executor, context, stop))
    try:
        spinner.start()
        assert wait(lambda: len(calls) >= 400, 30.0)  # a second of callbacks, or longer if busy
        started = time.monotonic()
        calls_before, asked_before = len(calls), stop.asked
        assert wait(lambda: time.monotonic() - started >= 1.0)
        callbacks, asked = len(calls) - calls_before, stop.asked - asked_before
        # once per poll period, not once per callback (spin_once asked it 400 times a second)
        assert callbacks >= 100 and asked <= 3 * (1.0 / STOP_POLL_S), (callbacks, asked)
        stop.requested = True
        requested = time.monotonic()
        spinner.join(timeout=10.0)
        assert not spinner.is_alive()
        assert time.monotonic() - requested < 5 * STOP_POLL_S + 1.0  # generous on a busy host
    finally:
        stop.requested = True
        spinner.join(timeout=10.0)
        executor.shutdown()
        node.destroy_node()
