"""Intra-process delivery of ``actuator/state`` from a simulator to the controller of its cell.

In a host of whole cells (``plant_host actuator_sim positioner_controller ...``) the simulator and
the controller of a cell share one process. Through the middleware each state would cost the
controller's executor a wake-up, a take and a decode of its own; most of a hosted controller's
CPU outside its control cycle (docs/performance.md, "Where a plant host's time goes"). Here, as
rclcpp's intra-process communication does, the simulator hands each state it publishes to its
controller directly: the sensor clock thread puts the bytes it published, and once per round of
steps (every simulator of the host due) it hands the controllers' executor one task, which runs
each cell's control cycle on its states in order (the events executor has no guard conditions,
and takes a task from any thread). The states still go out on the topic for
every other reader (recorders, the autotune, ``ros2 topic echo``); the hosted controller's own
subscription stays on the graph but is not taken, so a second publisher on that cell's topic (a
stray simulator, a forged state) does not reach it.

Bounded: at most :data:`MAX_PENDING` states wait per cell; a controllers' executor that stalled
gets the newest ones, as the topic's KEEP_LAST reader would, and its controllers count the gap in
their stamps as missed cycles. The controllers share the host's events executor, whose thread runs
:meth:`StateHandover.drain` as a task: a cycle never runs beside another callback of its node.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

from positioner_runtime.streams import STREAM_QOS

#: States kept per cell between two wake-ups of the controllers' executor: as many as a reader of
#: the topic keeps (STREAM_QOS is KEEP_LAST).
MAX_PENDING = STREAM_QOS.depth

Consumer = Callable[[bytes], None]
#: Has the executor of a controller run the callable given in its own thread; False if it cannot
#: yet (the node not spun).
Wake = Callable[[Callable[[], None]], bool]


class StateHandover:
    """Simulators put, per cell namespace; the controllers' executor drains, one task a
    round."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._consumers: dict[str, Consumer] = {}
        self._pending: dict[str, deque[bytes]] = {}
        self._wakes: dict[str, Wake] = {}
        self._woken = False

    def connect(self, namespace: str, consume: Consumer, wake: Wake) -> None:
        """The controller of ``namespace`` takes its states through ``consume``, called with the
        bytes of one state in the executor thread that ``wake`` has run :meth:`drain` (any
        controller's: they share one executor)."""
        with self._lock:
            self._consumers[namespace] = consume
            self._pending[namespace] = deque(maxlen=MAX_PENDING)
            self._wakes[namespace] = wake

    def disconnect(self, namespace: str) -> None:
        with self._lock:
            self._consumers.pop(namespace, None)
            self._pending.pop(namespace, None)
            self._wakes.pop(namespace, None)

    def put(self, namespace: str, data: bytes) -> None:
        """A state the simulator of ``namespace`` published (sensor clock thread)."""
        with self._lock:
            pending = self._pending.get(namespace)
            if pending is not None:
                pending.append(data)

    def round_done(self) -> None:
        """Every simulator due has stepped: wake the controllers' executor once, if any state
        waits and it was not woken already."""
        with self._lock:
            if self._woken or not any(self._pending.values()):
                return
            self._woken = True
            wake = next(iter(self._wakes.values()))
        if not wake(self.drain):
            with self._lock:
                self._woken = False

    def drain(self) -> None:
        """Run each controller on its waiting states, oldest first (the executor thread)."""
        with self._lock:
            self._woken = False
            work = [
                (self._consumers[namespace], list(pending))
                for namespace, pending in self._pending.items()
                if pending
            ]
            for pending in self._pending.values():
                pending.clear()
        for consume, states in work:
            for data in states:
                consume(data)
