"""When each message of a bag goes out on replay, and where: the timing core of ``positioner bag
play``. No ROS: the clock, the sleep, the publishing and the stop request are handed in, so the
whole of it runs on a virtual clock in the tests.

A message logged at bag time ``t`` goes out at play time ``anchor_s + (t - anchor_ns) / rate``
(:class:`Timeline`): the receive (log) times the recorder stamped, as ``ros2 bag play`` goes by,
so the replay repeats the spacing the recorder saw. A pause stops bag time; resuming moves the
anchor by the pause, so that nothing is sent in a burst to catch up. The messages are pulled from
the reader one at a time (:func:`play` never holds more than the next one), so a bag of any
length costs the reader's chunk, not the bag.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple, Protocol

from rosbags.interfaces import QosDurability, QosHistory, QosReliability

from positioner_bags.errors import BagError

if TYPE_CHECKING:
    from collections.abc import Callable, Collection, Iterable, Mapping, Sequence

    from rosbags.interfaces import Qos

__all__ = [
    'DEFAULT_DEPTH',
    'MAX_WAIT_S',
    'BagMessage',
    'ClockOutlet',
    'PlayControls',
    'PlayOptions',
    'PlayReport',
    'Remap',
    'ReplayQos',
    'Timeline',
    'parse_remap',
    'play',
    'remap_topic',
    'replay_qos',
    'route',
]

#: The longest single sleep of :func:`play`: how late a stop or a pause is noticed at most.
MAX_WAIT_S = 0.05
#: The history depth of a topic recorded without offered profiles (rosbag2's default, 10).
DEFAULT_DEPTH = 10


class BagMessage(NamedTuple):
    """One message as the reader yields it: its topic in the bag, its log time, its CDR bytes."""

    topic: str
    log_time_ns: int
    data: bytes


class Remap(NamedTuple):
    """``--remap SOURCE:=TARGET``: a topic, or a namespace and every topic under it."""

    source: str
    target: str


class PlayOptions(NamedTuple):
    """How to replay: ``rate`` times recorded speed, from ``offset_s`` after the bag's first
    message, over and over with ``loop``; only ``topics`` (bag names; None: all), each renamed by
    the first of ``remaps`` that matches it."""

    rate: float = 1.0
    offset_s: float = 0.0
    loop: bool = False
    topics: frozenset[str] | None = None
    remaps: tuple[Remap, ...] = ()


class ClockOutlet(NamedTuple):
    """Where the bag's time goes, and how often: ``publish(bag_time_ns)`` every ``period_s``."""

    period_s: float
    publish: Callable[[int], None]


class PlayReport(NamedTuple):
    """What a replay sent: messages, complete passes through the bag, and whether a stop ended
    it."""

    messages_sent: int
    loops_completed: int
    stopped: bool


class ReplayQos(NamedTuple):
    """The publisher QoS that serves whoever subscribed to the recorded publishers: reliable and
    transient local only where all of them were (as rosbag2's player adapts the offers)."""

    reliable: bool
    transient_local: bool
    depth: int


class Clock(Protocol):
    """Monotonic play time in seconds, and a sleep on it (``time.monotonic``/``time.sleep``, or a
    test's virtual clock)."""

    def now_s(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class StopRequest(Protocol):
    """Anything whose ``is_set()`` asks the replay to end (a signal flag, a threading.Event)."""

    def is_set(self) -> bool: ...


class PlayControls:
    """What another thread (the space key) asks of a running replay: pause or go on.

    A plain attribute, read by :func:`play` between its sleeps: no lock for a signal or a key
    reader to contend for.
    """

    def __init__(self) -> None:
        self.paused = False

    def toggle_pause(self) -> bool:
        """Pause a running replay, resume a paused one; whether it is paused now."""
        self.paused = not self.paused
        return self.paused


def parse_remap(spec: str) -> Remap:
    """``FROM:=TO`` with absolute names (a bag's topics are absolute); trailing slashes dropped."""
    source, separator, target = spec.partition(':=')
    if not separator or not source.startswith('/') or not target.startswith('/'):
        raise BagError(f'remap {spec!r} is not FROM:=TO with absolute names (/a:=/b)')
    if '//' in source or '//' in target or ' ' in spec:
        raise BagError(f'remap {spec!r} has an empty or blank name part')
    return Remap(source.rstrip('/') or '/', target.rstrip('/') or '/')


def remap_topic(topic: str, remaps: Sequence[Remap]) -> str:
    """``topic`` renamed by the first rule whose source is the topic itself or a namespace holding
    it (``/a:=/b`` makes ``/a/x`` ``/b/x`` and leaves ``/ab/x`` alone); unchanged if none does."""
    for remap in remaps:
        prefix = remap.source.rstrip('/')  # '' for '/': every topic lies under the root
        if topic == remap.source:
            return remap.target
        if topic.startswith(prefix + '/'):
            return remap.target.rstrip('/') + topic[len(prefix) :]
    return topic


def route(bag_topics: Collection[str], options: PlayOptions) -> dict[str, str]:
    """Each bag topic to replay, with the topic it is published on; BagError for a ``--topics``
    name the bag lacks, or two topics remapped onto one."""
    if options.topics is not None and (missing := sorted(options.topics - set(bag_topics))):
        raise BagError(
            f'not in the bag: {", ".join(missing)} (it holds {", ".join(sorted(bag_topics))})'
        )
    routes = {
        topic: remap_topic(topic, options.remaps)
        for topic in sorted(bag_topics)
        if options.topics is None or topic in options.topics
    }
    targets: dict[str, str] = {}
    for topic, target in routes.items():
        if (other := targets.setdefault(target, topic)) != topic:
            raise BagError(f'{other} and {topic} would both be published on {target}')
    return routes


def replay_qos(offered: Sequence[Qos]) -> ReplayQos:
    """The QoS to publish a recorded topic with, from its publishers' offered profiles.

    Best effort if any offer was: a best-effort publisher never reaches a reliable reader, so the
    topic's subscribers cannot have needed more (and a reliable replay of a 400 Hz stream would
    keep the middleware busy with acknowledgements the cell never paid for). Transient local only
    if every offer was (a latched topic, whose late joiners get its last messages). The deepest
    history recorded; rosbag2's default for a topic recorded without offers.
    """
    if not offered:
        return ReplayQos(reliable=True, transient_local=False, depth=DEFAULT_DEPTH)
    depths = [qos.depth for qos in offered if qos.history == QosHistory.KEEP_LAST and qos.depth]
    return ReplayQos(
        reliable=all(qos.reliability == QosReliability.RELIABLE for qos in offered),
        transient_local=all(qos.durability == QosDurability.TRANSIENT_LOCAL for qos in offered),
        depth=max(depths, default=DEFAULT_DEPTH),
    )


class Timeline:
    """Bag time against play time, ``rate`` bag seconds per play second, stopped while paused."""

    def __init__(self, rate: float, origin_ns: int, now_s: float) -> None:
        if not (math.isfinite(rate) and rate > 0):
            raise BagError(f'rate {rate} is not a number > 0')
        self.rate = rate
        self._anchor_ns, self._anchor_s = origin_ns, now_s
        self._paused_at_s: float | None = None

    @property
    def paused(self) -> bool:
        return self._paused_at_s is not None

    def restart(self, origin_ns: int, now_s: float) -> None:
        """Bag time ``origin_ns`` is now (a loop starting over)."""
        self._anchor_ns, self._anchor_s = origin_ns, now_s
        if self._paused_at_s is not None:
            self._paused_at_s = now_s

    def due_s(self, log_time_ns: int) -> float:
        """The play time at which a message logged at ``log_time_ns`` goes out (while running)."""
        return self._anchor_s + (log_time_ns - self._anchor_ns) * 1e-9 / self.rate

    def bag_time_ns(self, now_s: float) -> int:
        """The bag time at play time ``now_s``: what ``/clock`` says; frozen while paused."""
        at_s = self._paused_at_s if self._paused_at_s is not None else now_s
        return self._anchor_ns + round((at_s - self._anchor_s) * self.rate * 1e9)

    def pause(self, now_s: float) -> None:
        if self._paused_at_s is None:
            self._paused_at_s = now_s

    def resume(self, now_s: float) -> None:
        """Go on from the bag time of the pause: every later message is due that much later."""
        if self._paused_at_s is not None:
            self._anchor_s += now_s - self._paused_at_s
            self._paused_at_s = None


def play(
    messages: Callable[[Collection[str], int], Iterable[BagMessage]],
    start_ns: int,
    options: PlayOptions,
    outlets: Mapping[str, Callable[[bytes], None]],
    clock: Clock,
    stop: StopRequest,
    *,
    controls: PlayControls | None = None,
    clock_outlet: ClockOutlet | None = None,
) -> PlayReport:
    """Send the bag's messages, each to the outlet of its topic, at their recorded spacing.

    ``messages(topics, from_ns)`` yields the bag's messages of ``topics`` logged at or after
    ``from_ns``, in log-time order (the reader); it is called again for each pass of a loop.
    ``outlets`` maps each bag topic to replay to the function that sends its bytes (the routes of
    :func:`route`; a topic without one is skipped). ``clock_outlet`` gets the bag time every
    period of play time, also while paused (the pause's bag time), so that a subscriber on sim
    time sees the bag's time, and once before the first message. Returns when the
    bag (with ``loop``: never) is through, or within MAX_WAIT_S of ``stop`` being set.
    """
    controls = controls if controls is not None else PlayControls()
    from_ns = start_ns + round(options.offset_s * 1e9)
    timeline = Timeline(options.rate, from_ns, clock.now_s())
    next_clock_s = -math.inf if clock_outlet is not None else math.inf
    sent = loops = 0
    topics = frozenset(outlets)
    while True:
        sent_before = sent
        for topic, log_time_ns, data in messages(topics, from_ns):
            outlet = outlets.get(topic)
            if outlet is None:
                continue
            while True:  # until the message is due, keeping the clock, the pause and the stop
                if stop.is_set():
                    return PlayReport(sent, loops, stopped=True)
                now_s = clock.now_s()
                if controls.paused != timeline.paused:
                    (timeline.pause if controls.paused else timeline.resume)(now_s)
                if clock_outlet is not None and now_s >= next_clock_s:
                    clock_outlet.publish(timeline.bag_time_ns(now_s))
                    next_clock_s = now_s + clock_outlet.period_s
                wait_s = math.inf if timeline.paused else timeline.due_s(log_time_ns) - now_s
                if wait_s <= 0:
                    break
                clock.sleep(min(wait_s, MAX_WAIT_S, next_clock_s - now_s))
            outlet(data)
            sent += 1
        if not options.loop or stop.is_set() or sent == sent_before:  # a pass of nothing: done
            return PlayReport(sent, loops + 1, stopped=stop.is_set())
        loops += 1
        timeline.restart(from_ns, clock.now_s())
