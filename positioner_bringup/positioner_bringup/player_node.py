"""The bag player: the rclpy shell of ``positioner bag play`` around
:func:`positioner_bags.playback.play`.

It only wires: one publisher per replayed topic (its recorded type and QoS, its remapped name),
``clock`` in the player's namespace for sim-time subscribers, SIGINT/SIGTERM as the stop request,
and the space key as pause when stdin is the terminal's. The messages go out as the CDR bytes the
bag holds (``Publisher.publish(bytes)``): nothing is deserialised, so a replay costs a bag read and
a publish per message.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import termios
import threading
import time
import tty
from typing import TYPE_CHECKING

import rclpy
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg

from positioner_bags import BagError
from positioner_bags.info import bag_info
from positioner_bags.playback import (
    BagMessage,
    ClockOutlet,
    PlayControls,
    PlayOptions,
    PlayReport,
    ReplayQos,
    play,
    replay_qos,
    route,
)
from positioner_bags.reader import read_bag
from positioner_bringup.recorder_node import message_class
from positioner_runtime.names import CLOCK_TOPIC, PLAYER_NODE
from positioner_runtime.node_main import CLOCK_QOS, stop_signals

if TYPE_CHECKING:
    from collections.abc import Collection, Iterator, Mapping, Sequence
    from pathlib import Path

    from rclpy.publisher import Publisher

    from positioner_bags.playback import StopRequest

__all__ = ['play_bag', 'publisher_qos', 'wait_for_readers']

#: After the last message, how long each reliable publisher may take to have it acknowledged by
#: every subscriber, so that leaving the process does not take the bag's end with it.
FINAL_ACK_TIMEOUT_S = 2.0
#: How often the key reader looks for the end of the replay.
KEY_POLL_S = 0.1
#: How often a replay waiting for its readers looks at its publishers' matches.
READER_POLL_S = 0.05


class _MonotonicClock:
    """Play time on the host's monotonic clock."""

    @staticmethod
    def now_s() -> float:
        return time.monotonic()

    @staticmethod
    def sleep(seconds: float) -> None:
        time.sleep(seconds)


def publisher_qos(qos: ReplayQos) -> QoSProfile:
    """The rclpy profile of :func:`positioner_bags.playback.replay_qos`."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=qos.depth,
        reliability=ReliabilityPolicy.RELIABLE if qos.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if qos.transient_local
        else DurabilityPolicy.VOLATILE,
    )


def _in_terminal_foreground() -> bool:
    """stdin is a terminal, the controlling one of this process, which is in its foreground."""
    try:
        fd = sys.stdin.fileno()
        return os.isatty(fd) and os.tcgetpgrp(fd) == os.getpgrp()
    except (AttributeError, OSError, ValueError):  # no stdin, a replaced one, no controlling tty
        return False


@contextlib.contextmanager
def _space_pauses(controls: PlayControls, stop: StopRequest) -> Iterator[None]:
    """While inside, the space key toggles the pause, if stdin is the terminal and this process
    is in its foreground (a background read would stop the process with SIGTTIN). The terminal is
    in cbreak mode meanwhile (keys arrive one at a time, Ctrl-C still signals) and restored after.
    """
    if not _in_terminal_foreground():
        yield
        return
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    done = threading.Event()

    def read_keys() -> None:
        while not done.is_set() and not stop.is_set():
            if select.select([fd], [], [], KEY_POLL_S)[0] and os.read(fd, 1) == b' ':
                print('paused' if controls.toggle_pause() else 'resumed', file=sys.stderr)

    tty.setcbreak(fd)
    reader = threading.Thread(target=read_keys, name='keys', daemon=True)
    reader.start()
    try:
        yield
    finally:
        done.set()
        reader.join()
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def wait_for_readers(
    publishers: Mapping[str, Publisher], timeout_s: float, stop: StopRequest
) -> None:
    """Until every publisher has a reader matched, ``timeout_s`` passes or ``stop`` is set; the
    topics still without one said on stderr (they are played all the same).

    A publisher created just now matches a reader only once the two participants have discovered
    each other, which on a loaded machine can take seconds; a best-effort message sent before
    that reaches nobody (a recorder started beside the replay missed all but its last half
    second so once)."""
    deadline = time.monotonic() + timeout_s
    while not stop.is_set():
        unread = [topic for topic, pub in publishers.items() if pub.get_subscription_count() < 1]
        if not unread:
            return
        if time.monotonic() >= deadline:
            print(
                f'no reader matched within {timeout_s:g} s: {", ".join(sorted(unread))} '
                '(played all the same)',
                file=sys.stderr,
            )
            return
        time.sleep(READER_POLL_S)


def play_bag(
    path: Path,
    options: PlayOptions,
    *,
    clock_hz: float | None = None,
    namespace: str = '',
    args: Sequence[str] | None = None,
    wait_for_readers_s: float = 0.0,
) -> PlayReport:
    """Replay the bag at ``path`` until its end (``loop``: until stopped) or SIGINT/SIGTERM.

    ``clock_hz``: publish the bag's time on ``clock`` (``/clock`` at the root; the player's
    ``namespace`` puts it where that cell's nodes on sim time listen) this often.
    ``wait_for_readers_s``: first wait up to this long until every topic's publisher has matched
    a reader (:func:`wait_for_readers`). BagError for a bag that cannot be read, or options that
    do not fit it.
    """
    with stop_signals() as stop:  # from the first moment: Ctrl-C while the bag opens ends cleanly
        info = bag_info(path)
        if not 0 <= options.offset_s <= info.duration_s:
            raise BagError(
                f'start offset {options.offset_s} s is outside the bag (0 to '
                f'{info.duration_s:.3f} s)'
            )
        with read_bag(path) as reader:
            connections = {connection.topic: connection for connection in reader.connections}
            routes = route(connections, options)

            def messages(topics: Collection[str], from_ns: int) -> Iterator[BagMessage]:
                chosen = [connections[topic] for topic in topics]
                for connection, log_time_ns, data in reader.messages(chosen, start=from_ns):
                    yield BagMessage(connection.topic, log_time_ns, data)

            context = rclpy.Context()
            try:
                rclpy.init(
                    args=args, context=context, signal_handler_options=SignalHandlerOptions.NO
                )
                node = Node(PLAYER_NODE, namespace=namespace, context=context)
                try:
                    publishers = {
                        topic: node.create_publisher(
                            message_class(connections[topic].msgtype),
                            target,
                            publisher_qos(replay_qos(connections[topic].ext.offered_qos_profiles)),
                        )
                        for topic, target in routes.items()
                    }
                    clock = node.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)

                    def publish_clock(bag_time_ns: int) -> None:
                        sec, nanosec = divmod(bag_time_ns, 10**9)
                        clock.publish(ClockMsg(clock=Time(sec=sec, nanosec=nanosec)))

                    if wait_for_readers_s > 0:
                        wait_for_readers(publishers, wait_for_readers_s, stop)
                    controls = PlayControls()
                    with _space_pauses(controls, stop):
                        report = play(
                            messages,
                            info.start_ns,
                            options,
                            {topic: publisher.publish for topic, publisher in publishers.items()},
                            _MonotonicClock(),
                            stop,
                            controls=controls,
                            clock_outlet=ClockOutlet(1.0 / clock_hz, publish_clock)
                            if clock_hz
                            else None,
                        )
                    if not report.stopped:
                        for publisher in publishers.values():
                            if publisher.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                                publisher.wait_for_all_acked(Duration(seconds=FINAL_ACK_TIMEOUT_S))
                finally:
                    node.destroy_node()
            finally:
                rclpy.try_shutdown(context=context)
    return report
