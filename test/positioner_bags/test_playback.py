"""The replay's timing core on a virtual clock: rate, start offset, loop, pause, topic filter and
remap, the clock it publishes, and the QoS a recorded topic is replayed with."""

from __future__ import annotations

import pytest
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from positioner_bags import BagError
from positioner_bags.playback import (
    MAX_WAIT_S,
    BagMessage,
    ClockOutlet,
    PlayControls,
    PlayOptions,
    Remap,
    ReplayQos,
    parse_remap,
    play,
    remap_topic,
    replay_qos,
    route,
)

START_NS = 1_800_000_000_000_000_000
STATE, COMMAND = '/a/actuator/state', '/a/positioner/command'
# A state every 10 ms for 1 s, a command every 250 ms (logged 1 ms after its state).
BAG = sorted(
    [BagMessage(STATE, START_NS + i * 10_000_000, b's%d' % i) for i in range(100)]
    + [BagMessage(COMMAND, START_NS + i * 250_000_000 + 1_000_000, b'c%d' % i) for i in range(4)],
    key=lambda message: message.log_time_ns,
)
# The virtual clock is exact; the play time of a message is its due time, to float rounding.
TOLERANCE_S = 1e-9


class VirtualClock:
    """Play time that passes only in ``sleep``; ``at[t]`` is called once when time reaches t."""

    def __init__(self, start_s: float = 100.0) -> None:
        self.t_s = start_s
        self.at: dict[float, object] = {}

    def now_s(self) -> float:
        return self.t_s

    def sleep(self, seconds: float) -> None:
        assert 0 < seconds <= MAX_WAIT_S + TOLERANCE_S
        self.t_s += seconds
        for moment in [m for m in self.at if m <= self.t_s]:
            self.at.pop(moment)()


class Never:
    def is_set(self) -> bool:
        return False


class After:
    """A stop request set once ``count`` messages have gone out."""

    def __init__(self, sent: list, count: int) -> None:
        self.sent, self.count = sent, count

    def is_set(self) -> bool:
        return len(self.sent) >= self.count


def source(topics, from_ns):
    """The bag as the reader yields it: the topics asked for, from ``from_ns`` on."""
    return (m for m in BAG if m.topic in topics and m.log_time_ns >= from_ns)


def run(options=PlayOptions(), clock=None, stop=None, **kwargs):
    """Play BAG; (topic, play time relative to the start, data) of each message sent, and the
    report."""
    clock = clock or VirtualClock()
    begin_s, sent = clock.now_s(), []
    routes = route({m.topic for m in BAG}, options)
    outlets = {
        topic: (lambda data, target=target: sent.append((target, clock.now_s() - begin_s, data)))
        for topic, target in routes.items()
    }
    report = play(source, START_NS, options, outlets, clock, stop or Never(), **kwargs)
    return sent, report


def due_s(message: BagMessage, rate: float = 1.0, offset_s: float = 0.0) -> float:
    return ((message.log_time_ns - START_NS) * 1e-9 - offset_s) / rate


@pytest.mark.parametrize('rate', [1.0, 0.5, 4.0])
def test_each_message_goes_out_at_its_recorded_spacing_scaled_by_the_rate(rate):
    sent, report = run(PlayOptions(rate=rate))
    assert [(topic, data) for topic, _, data in sent] == [(m.topic, m.data) for m in BAG]
    assert [t for _, t, _ in sent] == pytest.approx([due_s(m, rate) for m in BAG], abs=TOLERANCE_S)
    assert report == (len(BAG), 1, False)


def test_a_start_offset_skips_what_came_before_it_and_starts_at_once():
    sent, _ = run(PlayOptions(offset_s=0.5))
    later = [m for m in BAG if m.log_time_ns >= START_NS + 500_000_000]
    assert [data for *_, data in sent] == [m.data for m in later]
    assert sent[0][1] == pytest.approx(0.0, abs=TOLERANCE_S)
    assert [t for _, t, _ in sent] == pytest.approx(
        [due_s(m, offset_s=0.5) for m in later], abs=TOLERANCE_S
    )


def test_a_loop_starts_over_from_the_offset_after_the_last_message_until_stopped():
    sent: list = []
    clock = VirtualClock()
    begin_s = clock.now_s()
    options = PlayOptions(loop=True, offset_s=0.5)
    later = [m for m in BAG if m.log_time_ns >= START_NS + 500_000_000]
    stop = After(sent, 2 * len(later) + 3)
    outlets = {
        topic: (lambda data: sent.append((clock.now_s() - begin_s, data)))
        for topic in (STATE, COMMAND)
    }
    report = play(source, START_NS, options, outlets, clock, stop)
    assert report == (2 * len(later) + 3, 2, True)
    assert [data for _, data in sent] == [m.data for m in later * 3][: len(sent)]
    pass_s = due_s(later[-1], offset_s=0.5)  # the second pass starts as the first one ends
    assert sent[len(later)][0] == pytest.approx(pass_s, abs=TOLERANCE_S)
    assert sent[2 * len(later)][0] == pytest.approx(2 * pass_s, abs=TOLERANCE_S)


def test_a_pause_stops_bag_time_and_the_rest_follows_at_its_spacing_after_the_resume():
    controls, clock = PlayControls(), VirtualClock(start_s=0.0)
    clock.at[0.3] = controls.toggle_pause  # pause at 0.3 s play time, resume 2 s later
    clock.at[2.3] = controls.toggle_pause
    ticks: list[tuple[float, int]] = []
    sent, _ = run(
        clock=clock,
        controls=controls,
        clock_outlet=ClockOutlet(0.1, lambda bag_ns: ticks.append((clock.now_s(), bag_ns))),
    )
    times = {data: t for _, t, data in sent}
    assert all(times[m.data] == pytest.approx(due_s(m), abs=TOLERANCE_S) for m in BAG[:31])
    # Noticed within one sleep of MAX_WAIT_S: what is due in the pause waits for the resume.
    resumed_late_s = 2.0 + MAX_WAIT_S
    for message in BAG[32:]:
        assert due_s(message) + 2.0 - TOLERANCE_S <= times[message.data], message
        assert times[message.data] <= due_s(message) + resumed_late_s + TOLERANCE_S, message
    # The clock goes on ticking during the pause, at the bag time of the pause.
    paused = [bag_ns for t, bag_ns in ticks if 0.3 + MAX_WAIT_S < t < 2.3]
    assert len(paused) >= 19 and len(set(paused)) == 1
    assert (paused[0] - START_NS) * 1e-9 == pytest.approx(0.3, abs=MAX_WAIT_S)


def test_the_clock_is_published_at_its_period_with_the_bag_time():
    clock = VirtualClock()
    begin_s = clock.now_s()
    ticks: list[tuple[float, int]] = []
    run(
        PlayOptions(rate=2.0),
        clock=clock,
        clock_outlet=ClockOutlet(
            0.025, lambda bag_ns: ticks.append((clock.now_s() - begin_s, bag_ns))
        ),
    )
    assert ticks[0] == (0.0, START_NS)  # before the first message
    gaps = [b[0] - a[0] for a, b in zip(ticks, ticks[1:])]
    assert max(gaps) <= 0.025 + TOLERANCE_S
    assert len(ticks) >= due_s(BAG[-1], rate=2.0) / 0.025  # a tick every period, to the end
    for t_s, bag_ns in ticks:  # bag time runs at twice play time
        assert (bag_ns - START_NS) * 1e-9 == pytest.approx(2.0 * t_s, abs=1e-9)


def test_only_the_topics_asked_for_go_out_and_a_topic_the_bag_lacks_is_refused():
    sent, report = run(PlayOptions(topics=frozenset({COMMAND})))
    assert [data for *_, data in sent] == [b'c0', b'c1', b'c2', b'c3']
    assert report.messages_sent == 4
    with pytest.raises(BagError, match=r'not in the bag: /b/actuator/state \(it holds '):
        route({STATE, COMMAND}, PlayOptions(topics=frozenset({'/b/actuator/state'})))


def test_a_namespace_remap_moves_every_topic_under_it_and_a_topic_remap_one():
    sent, _ = run(PlayOptions(remaps=(parse_remap('/a:=/b/c'),)))
    assert {topic for topic, *_ in sent} == {'/b/c/actuator/state', '/b/c/positioner/command'}
    rules = (parse_remap('/a/positioner/command:=/cmd'), parse_remap('/a/:=/z'))
    assert route({STATE, COMMAND, '/ab/x'}, PlayOptions(remaps=rules)) == {
        STATE: '/z/actuator/state',
        COMMAND: '/cmd',  # the first rule that matches
        '/ab/x': '/ab/x',  # /a is no namespace of /ab
    }
    assert remap_topic('/x/y', (Remap('/', '/ns'),)) == '/ns/x/y'
    assert remap_topic('/ns/x/y', (Remap('/ns', '/'),)) == '/x/y'


def test_remaps_that_are_not_absolute_pairs_or_collide_are_refused():
    for spec in ('a:=/b', '/a:=b', '/a=/b', '/a', '/a//b:=/c', '/a:=/b c'):
        with pytest.raises(BagError, match='remap'):
            parse_remap(spec)
    with pytest.raises(BagError, match='would both be published on /x'):
        route({STATE, COMMAND}, PlayOptions(remaps=(Remap(STATE, '/x'), Remap(COMMAND, '/x'))))


def test_a_stop_ends_the_replay_between_messages():
    sent: list = []
    report = play(
        source,
        START_NS,
        PlayOptions(),
        {STATE: sent.append, COMMAND: sent.append},
        VirtualClock(),
        After(sent, 10),
    )
    assert report == (10, 0, True) and len(sent) == 10


def test_an_empty_pass_ends_a_loop():
    report = play(
        lambda topics, from_ns: iter(()),
        START_NS,
        PlayOptions(loop=True),
        {STATE: lambda data: None},
        VirtualClock(),
        Never(),
    )
    assert report == (0, 1, False)


def test_a_rate_that_is_no_positive_number_is_refused():
    for rate in (0.0, -1.0, float('nan'), float('inf')):
        with pytest.raises(BagError, match='rate'):
            run(PlayOptions(rate=rate))


def qos(reliability, durability, depth=5, history=QosHistory.KEEP_LAST) -> Qos:
    zero = QosTime(0, 0)
    return Qos(
        history, depth, reliability, durability, zero, zero, QosLiveliness.AUTOMATIC, zero, False
    )


def test_a_topic_is_replayed_with_the_qos_every_recorded_publisher_offered():
    sensor = qos(QosReliability.BEST_EFFORT, QosDurability.VOLATILE)
    latched = qos(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, depth=1)
    plain = qos(QosReliability.RELIABLE, QosDurability.VOLATILE, depth=10)
    assert replay_qos([sensor]) == ReplayQos(reliable=False, transient_local=False, depth=5)
    assert replay_qos([latched]) == ReplayQos(reliable=True, transient_local=True, depth=1)
    # Publishers that differ: what the weakest of them offered, the deepest history.
    assert replay_qos([latched, plain]) == ReplayQos(True, False, 10)
    assert replay_qos([plain, sensor]) == ReplayQos(False, False, 10)
    assert replay_qos([]) == ReplayQos(True, False, 10)  # rosbag2's default
    assert (
        replay_qos([qos(QosReliability.RELIABLE, QosDurability.VOLATILE, 0, QosHistory.KEEP_ALL)])[
            2
        ]
        == 10
    )
