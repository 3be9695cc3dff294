"""Intra-process delivery of ``actuator/state`` from a simulator to the controller of its cell,
and of ``actuator/drive`` back.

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

An autotune hosted beside them takes the same states while it strokes the valve (:meth:`tap`):
its 400 Hz sampler then costs the host no wake-up of a thread of its own and no delivery through
the middleware, the larger part of a stroking autotune's CPU; its samples are the controller's,
handed over in the same task right after them.

The other way, each drive the controller publishes is handed to its cell's simulator
(:meth:`put_drive`, :meth:`take_drive`): the newest one waits for the simulator's next step, as
the newest sample of its KEEP_LAST reader would, without the middleware's delivery into that
reader and the two takes a step of polling it. The drive still goes out on the topic for every
other reader; the hosted simulator's subscription stays on the graph (it counts the topic's
writers) but is not taken, so a peer's drive does not reach the valve.

Bounded: at most :data:`MAX_PENDING` states wait per cell for its controller; a controllers'
executor that stalled gets the newest ones, as the topic's KEEP_LAST reader would, and its
controllers count the gap in their stamps as missed cycles. A tap keeps as many as its own
subscription would (its ``depth``). The controllers share the host's events executor, whose thread
runs :meth:`CellHandover.drain` as a task: a cycle never runs beside another callback of its
node.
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


class CellHandover:
    """The states of a host's cells, put by their simulators per cell namespace and drained by
    the controllers' executor one task a round, and their drives the other way."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        # per namespace: the controller's reader first, then the taps, each with its own queue
        self._readers: dict[str, list[tuple[Consumer, deque[bytes]]]] = {}
        self._wakes: dict[str, Wake] = {}
        self._woken = False
        self._drives: dict[str, bytes] = {}  # per namespace: the newest drive not yet taken

    def connect(self, namespace: str, consume: Consumer, wake: Wake) -> None:
        """The controller of ``namespace`` takes its states through ``consume``, called with the
        bytes of one state in the executor thread that ``wake`` has run :meth:`drain` (any
        controller's: they share one executor)."""
        with self._lock:
            self._readers[namespace] = [(consume, deque(maxlen=MAX_PENDING))]
            self._wakes[namespace] = wake

    def disconnect(self, namespace: str) -> None:
        """The controller of ``namespace`` and every tap of that cell take no more states; its
        drive not yet taken is dropped."""
        with self._lock:
            self._readers.pop(namespace, None)
            self._wakes.pop(namespace, None)
            self._drives.pop(namespace, None)

    def tap(self, namespace: str, consume: Consumer, depth: int) -> bool:
        """``consume`` takes every state of ``namespace`` from the next one on, after its
        controller, in the same thread, keeping at most ``depth`` waiting; False (nothing tapped)
        if no controller of that cell takes its states here."""
        with self._lock:
            readers = self._readers.get(namespace)
            if readers is None:
                return False
            readers.append((consume, deque(maxlen=depth)))
            return True

    def untap(self, namespace: str, consume: Consumer) -> None:
        """``consume`` takes no more states (the waiting ones are dropped)."""
        with self._lock:
            readers = self._readers.get(namespace, [])
            readers[1:] = [reader for reader in readers[1:] if reader[0] != consume]

    def put(self, namespace: str, data: bytes) -> None:
        """A state the simulator of ``namespace`` published (sensor clock thread)."""
        with self._lock:
            for _consume, pending in self._readers.get(namespace, ()):
                pending.append(data)

    def put_drive(self, namespace: str, data: bytes) -> None:
        """A drive the controller of ``namespace`` published (its executor's thread); it replaces
        one not yet taken."""
        with self._lock:
            self._drives[namespace] = data

    def take_drive(self, namespace: str) -> bytes | None:
        """The newest drive of ``namespace`` put since the last take, or None (the sensor clock's
        thread)."""
        with self._lock:
            return self._drives.pop(namespace, None)

    def round_done(self) -> None:
        """Every simulator due has stepped: wake the controllers' executor once, if any state
        waits and it was not woken already."""
        with self._lock:
            if self._woken or not any(
                pending for readers in self._readers.values() for _consume, pending in readers
            ):
                return
            self._woken = True
            wake = next(iter(self._wakes.values()))
        if not wake(self.drain):
            with self._lock:
                self._woken = False

    def drain(self) -> None:
        """Run each cell's controller, then its taps, on their waiting states, oldest first (the
        executor thread)."""
        with self._lock:
            self._woken = False
            work = []
            for readers in self._readers.values():
                for consume, pending in readers:
                    if pending:
                        work.append((consume, list(pending)))
                        pending.clear()
        for consume, states in work:
            for data in states:
                consume(data)


def handover_kwargs(cell_handover: CellHandover | None) -> dict[str, object]:
    """A node kind's ``HOST_SHARED``: in a host of whole cells, the handover as the keyword
    argument ``cell_handover`` of its NODE; nothing otherwise."""
    return {} if cell_handover is None else {'cell_handover': cell_handover}
