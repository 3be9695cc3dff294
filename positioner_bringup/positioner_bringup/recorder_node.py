"""The bag_recorder node: records the cell's topics, as the serialized messages it receives, into a
rosbag2 bag.

``BagRecorder`` composes into any executor and has a ``close()``; ``record()`` runs one on its own
until SIGINT or SIGTERM, as ``bag_recorder`` (what ``positioner cell --record`` starts) and
``positioner record`` do, or until writing the bag fails (a full disk): then it reports ERROR on
/diagnostics at once and exits non-zero, the bag left as a kill leaves it.
"""

from __future__ import annotations

import functools
import importlib
import sys
from dataclasses import dataclass, field
from datetime import datetime
from typing import TYPE_CHECKING, Any

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.duration import Duration
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSCompatibility,
    QoSProfile,
    ReliabilityPolicy,
    qos_check_compatible,
)
from rclpy.signals import SignalHandlerOptions
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from positioner_bags import BagError, ThreadedBagWriter, TopicSelection, TopicStats, format_stats
from positioner_bags.threaded_writer import QUEUE_BYTES
from positioner_runtime import diagnostics
from positioner_runtime.names import (
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    RECORDER_NODE,
    STATE_TOPIC,
    STATUS_TOPIC,
)
from positioner_runtime.node_main import ignore_stop_signals, stop_signals
from positioner_runtime.write_protect import declare_write_protect

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rclpy.subscription import Subscription
    from rclpy.topic_endpoint_info import TopicEndpointInfo

# The cell's topics, typed so that they are subscribed at once, before their publishers are
# discovered.
DEFAULT_TOPICS = (
    f'{STATE_TOPIC}:positioner_msgs/msg/ActuatorState',
    f'{DRIVE_TOPIC}:std_msgs/msg/Float64',
    f'{COMMAND_TOPIC}:std_msgs/msg/Float64',
    f'{STATUS_TOPIC}:positioner_msgs/msg/PositionerStatus',
    f'{DIAGNOSTICS_TOPIC}:diagnostic_msgs/msg/DiagnosticArray',
)
# Subscribed before any publisher shows up (type given): the cell's 400 Hz streams are best effort,
# the rest reliable.
BEST_EFFORT_TOPICS = (STATE_TOPIC, DRIVE_TOPIC)
# Messages the middleware keeps per topic while the executor is busy: 2.5 s at 400 Hz.
HISTORY_DEPTH = 1000
RELIABLE_RECORDING = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=HISTORY_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
BEST_EFFORT_RECORDING = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=HISTORY_DEPTH,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
# How often the graph is searched for new topics and publishers (as `ros2 bag record` polls).
DISCOVERY_PERIOD_S = 0.1
# record(): how long a spin waits, which bounds how late a signal is noticed.
SPIN_TIMEOUT_S = 0.1
# record(): after a stop request, spins that bring no message before the bag is closed.
DRAIN_IDLE_SPINS = 3
# How often the recorder looks for a failed write: with the writer's flush period (0.5 s), a full
# disk is on /diagnostics within about 0.6 s.
FAILURE_CHECK_PERIOD_S = 0.1
# record(): how long a failed recorder waits for its ERROR status to reach the subscribers.
FAILURE_REPORT_TIMEOUT_S = 2.0
# The range of max_queue_bytes: at least a few large messages, at most what a host can spare.
QUEUE_BYTES_RANGE = (2**20, 2**36)
#: What the split limits take (0 = no split): up to a year a file, and a petabyte.
SPLIT_DURATION_RANGE_S = (0.0, 365 * 86400.0)
SPLIT_BYTES_RANGE = (0, 2**50)
#: What the recorder counts of each topic and reports on /diagnostics (TopicStats' fields).
REPORTED_COUNTS = ('received', 'written', 'dropped', 'discarded')


def count_key(topic: str, count: str) -> str:
    """The /diagnostics key of the recorder's ``count`` (one of REPORTED_COUNTS) of ``topic``."""
    return f'{topic} {count}'


@dataclass
class _Topic:
    """What the recorder knows of one topic: its type once given or discovered, its subscription,
    and whether the bag has it yet (with its publishers' QoS) or holds its first messages back."""

    msgtype: str | None
    message_class: Any = None
    subscription: Subscription | None = None
    single_publisher: bool = False
    skipped: bool = False
    in_bag: bool = False
    held: list[tuple[bytes, int, int | None, int | None]] = field(default_factory=list)


def parse_topic(spec: str) -> tuple[str, str | None]:
    """``NAME`` or ``NAME:TYPE`` (``actuator/state:positioner_msgs/msg/ActuatorState``) as (name,
    type or None)."""
    name, _, msgtype = spec.partition(':')
    if not name or (msgtype and msgtype.count('/') != 2):
        raise BagError(f'topic {spec!r} is not NAME or NAME:package/msg/Type')
    return name, msgtype or None


def message_class(msgtype: str) -> Any:
    """The rclpy class of ``package/kind/Name``, also for service and action parts
    (``Autotune_Request``)."""
    package, kind, name = msgtype.split('/')
    try:
        interface = getattr(importlib.import_module(f'{package}.{kind}'), name.split('_', 1)[0])
        return getattr(sys.modules[interface.__module__], name)
    except (ImportError, AttributeError) as err:
        raise BagError(f'type {msgtype!r} has no Python message class here: {err}') from err


def recording_qos(
    publishers: Sequence[TopicEndpointInfo], depth: int = HISTORY_DEPTH
) -> QoSProfile:
    """A subscription every publisher can serve: reliable and transient-local only if all of them
    are; keeping ``depth`` messages (the Foxglove bridge keeps fewer than the recorder)."""

    def every(policy: str, value: object) -> bool:
        return all(getattr(publisher.qos_profile, policy) == value for publisher in publishers)

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE
        if every('reliability', ReliabilityPolicy.RELIABLE)
        else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if every('durability', DurabilityPolicy.TRANSIENT_LOCAL)
        else DurabilityPolicy.VOLATILE,
    )


def bag_qos(profile: QoSProfile) -> Qos:
    """A publisher's QoS as the bag stores it (``offered_qos_profiles``), for replay with the same
    QoS."""

    def span(duration: Duration) -> QosTime:
        return QosTime(*divmod(duration.nanoseconds, 10**9))

    return Qos(
        QosHistory[profile.history.name],
        profile.depth,
        QosReliability[profile.reliability.name],
        QosDurability[profile.durability.name],
        span(profile.deadline),
        span(profile.lifespan),
        QosLiveliness[profile.liveliness.name],
        span(profile.liveliness_lease_duration),
        profile.avoid_ros_namespace_conventions,
    )


class BagRecorder(Node):
    """Records topics into a bag as serialized messages, without deserialising them.

    A topic is subscribed once its type is known: given (``NAME:TYPE``, subscribed at once) or
    taken from its publishers, with a QoS they can all serve; topics that appear later are found by
    a timer. A topic enters the bag once its publishers are known, with their QoS as the offered
    profiles a replay uses (as ``ros2 bag record`` stores them); what a topic subscribed at once
    receives before that is held back and written then. Each message is stamped with its receive
    time (the ROS clock under sim time) and its publisher's send time, as Jazzy's recorder does.
    Parameters (read-only, defaulting to the constructor's arguments): ``output`` (the bag
    directory, empty = ``rosbag2_<date>-<time>``), ``topics``, ``regex`` and ``exclude_regex``
    (more topics, found in the graph, and topics left out:
    :class:`positioner_bags.TopicSelection`), ``storage`` (mcap, sqlite3), ``compress``,
    ``max_bag_duration`` and ``max_bag_size`` (rosbag2's split into numbered storage files; 0 =
    none), ``overwrite``, ``max_queue_bytes`` (the bound of the queue to the writer thread;
    messages beyond it are discarded, counted, and reported WARN on /diagnostics). A write that
    fails stops the recording: ``failed`` holds the error, reported ERROR on /diagnostics within
    FAILURE_CHECK_PERIOD_S; ``write_protect`` (positioner_runtime.write_protect).
    """

    def __init__(
        self,
        *,
        output: str = '',
        topics: Sequence[str] = DEFAULT_TOPICS,
        regex: str = '',
        exclude_regex: str = '',
        storage: str = 'mcap',
        compress: bool = False,
        max_bag_duration: float = 0.0,
        max_bag_size: int = 0,
        overwrite: bool = False,
        max_queue_bytes: int = QUEUE_BYTES,
        **node_kwargs: Any,
    ) -> None:
        super().__init__(RECORDER_NODE, **node_kwargs)

        def read_only(
            description: str, **fields: Any
        ) -> ParameterDescriptor:  # one each: rclpy names it
            return ParameterDescriptor(description=description, read_only=True, **fields)

        output = self.declare_parameter(
            'output', output, read_only("bag directory; '' = rosbag2_<date>-<time>")
        ).value or datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        specs = self.declare_parameter(
            'topics',
            list(topics),
            read_only(
                'topics to record, NAME or NAME:package/msg/Type',
                type=ParameterType.PARAMETER_STRING_ARRAY,
            ),
        ).value
        regex = self.declare_parameter(
            'regex', regex, read_only('record also every topic whose whole name matches')
        ).value
        exclude_regex = self.declare_parameter(
            'exclude_regex', exclude_regex, read_only('record no topic whose whole name matches')
        ).value
        storage = self.declare_parameter('storage', storage, read_only('mcap | sqlite3')).value
        compress = self.declare_parameter(
            'compress', compress, read_only('zstd-compress the messages')
        ).value
        max_bag_duration = self.declare_parameter(
            'max_bag_duration',
            float(max_bag_duration),
            read_only(
                'start a new storage file after this many seconds; 0 = never',
                floating_point_range=[
                    FloatingPointRange(
                        from_value=SPLIT_DURATION_RANGE_S[0], to_value=SPLIT_DURATION_RANGE_S[1]
                    )
                ],
            ),
        ).value
        max_bag_size = self.declare_parameter(
            'max_bag_size',
            max_bag_size,
            read_only(
                'start a new storage file at this many bytes; 0 = never',
                integer_range=[
                    IntegerRange(
                        from_value=SPLIT_BYTES_RANGE[0], to_value=SPLIT_BYTES_RANGE[1], step=1
                    )
                ],
            ),
        ).value
        overwrite = self.declare_parameter(
            'overwrite',
            overwrite,
            read_only('replace a bag already at output (its metadata and storage files only)'),
        ).value
        declare_write_protect(self)  # on: use_sim_time, the one writable parameter, is refused too
        low, high = QUEUE_BYTES_RANGE
        max_queue_bytes = self.declare_parameter(
            'max_queue_bytes',
            max_queue_bytes,
            read_only(
                'bound of the queue to the writer thread, bytes (each message counted with 200 '
                'bytes more); a message beyond it is discarded and counted (WARN on /diagnostics)',
                integer_range=[IntegerRange(from_value=low, to_value=high, step=1)],
            ),
        ).value

        self._selection = TopicSelection(regex, exclude_regex)
        self._topics: dict[str, _Topic] = {}
        for spec in specs:
            name, msgtype = parse_topic(spec)
            try:
                resolved = self.resolve_topic_name(name)
            except (NameValidationException, RuntimeError) as err:
                raise BagError(f'topic {name!r} is not a valid topic name: {err}') from err
            if not self._selection.excluded(resolved):
                self._topics[resolved] = _Topic(msgtype)
        # A cell's sensor topic in this namespace or, for a plant's recorder, under any cell's
        # namespace.
        self._best_effort = {
            name
            for name in self._topics
            for relative in BEST_EFFORT_TOPICS
            if name == self.resolve_topic_name(relative) or name.endswith(f'/{relative}')
        }
        self._queue_bytes = max_queue_bytes
        self._recording = ThreadedBagWriter(
            output,
            storage=storage,
            compress=compress,
            overwrite=overwrite,
            queue_bytes=max_queue_bytes,
            max_file_duration_s=max_bag_duration,
            max_file_bytes=max_bag_size,
        )
        self.failed: Exception | None = None
        self.bag_path = self._recording.writer.path
        self.get_logger().info(
            f'recording {", ".join(self._topics)}'
            f'{f" and the topics matching {regex}" if regex else ""} into {self.bag_path} '
            f'({storage}{", zstd" if compress else ""})'
        )
        for name, topic in self._topics.items():
            if topic.msgtype is not None:
                self._subscribe(name, topic, ())
        self._timer = self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self._diagnostics_pub = diagnostics.create_publisher(self)
        self._diagnostics_timer = self.create_timer(
            diagnostics.PERIOD_S, self._publish_diagnostics
        )
        self._failure_timer = self.create_timer(FAILURE_CHECK_PERIOD_S, self._check_writing)

    @property
    def received(self) -> int:
        """Messages received on all topics so far."""
        return self._recording.received

    def stats(self) -> tuple[TopicStats, ...]:
        """Received, written and dropped messages per recorded topic."""
        return self._recording.stats()

    def close(self) -> tuple[TopicStats, ...]:
        """Stop recording and finalise the bag; returns the counts. Call once no executor spins
        this node."""
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self.destroy_timer(self._diagnostics_timer)
            self.destroy_timer(self._failure_timer)
            self._timer = None
            for name, topic in self._topics.items():
                if topic.subscription is not None:
                    self.destroy_subscription(topic.subscription)
                    topic.subscription = None
                if topic.held and self.failed is None:  # publishers never seen in the graph:
                    self._enter_bag(name, topic, ())  # no offered QoS to store
            self.get_logger().info(f'closing {self.bag_path}')
        return self._recording.close()

    def destroy_node(self) -> None:
        try:
            self.close()
        finally:
            super().destroy_node()

    def wait_for_diagnostics_delivered(self, timeout_s: float) -> bool:
        """Whether every subscriber acknowledged the statuses published so far, within
        ``timeout_s``."""
        return self._diagnostics_pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def _check_writing(self) -> None:
        """A failed write stops the recording: reported ERROR at once, not at the next period."""
        if self.failed is None and (error := self._recording.error) is not None:
            self.failed = error
            self.get_logger().error(
                f'writing {self.bag_path} failed: {error}; recording stopped, what was written '
                f'before is kept (`positioner bag repair {self.bag_path}` completes it)'
            )
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        stats = self.stats()
        dropped = sum(s.dropped for s in stats)
        discarded = sum(s.discarded for s in stats)
        if self.failed is not None:
            level, message = (
                diagnostics.ERROR,
                f'writing the bag failed, recording stopped: {self.failed}',
            )
        elif discarded:
            level, message = (
                diagnostics.WARN,
                f'{discarded} messages discarded: the queue to the writer '
                f'({self._queue_bytes} bytes) was full',
            )
        elif dropped:
            level, message = (
                diagnostics.WARN,
                f'{dropped} messages dropped before reaching the recorder',
            )
        else:
            level, message = diagnostics.OK, f'recording {len(stats)} topics'
        values = {
            'bag': self.bag_path,
            'queued bytes': self._recording.queued_bytes,
            **{
                count_key(s.topic, count): getattr(s, count)
                for s in stats
                for count in REPORTED_COUNTS
            },
        }
        diagnostics.publish(
            self,
            self._diagnostics_pub,
            'recording',
            level,
            message,
            values,
            hardware_id=str(self.bag_path),
        )

    def _discover(self) -> None:
        """Take the new topics the regex selects; subscribe to topics whose publishers appeared;
        resubscribe where a publisher cannot serve our QoS."""
        for name, _ in self.get_topic_names_and_types():
            if name not in self._topics and self._selection.included(name):
                self._topics[name] = _Topic(None)
        for name, topic in self._topics.items():
            if topic.skipped:
                continue
            publishers = self.get_publishers_info_by_topic(name)
            topic.single_publisher = len(publishers) == 1
            if not publishers:
                continue
            types = sorted({publisher.topic_type for publisher in publishers})
            if topic.msgtype is None and len(types) == 1:
                topic.msgtype = types[0]
            if topic.msgtype not in types:
                self.get_logger().warn(
                    f'not recording {name}: its publishers send {", ".join(types)}'
                    + (f', not {topic.msgtype}' if topic.msgtype else '')
                )
                topic.skipped = True
            elif topic.subscription is None:
                self._subscribe(name, topic, publishers)
            elif not topic.in_bag:
                self._enter_bag(name, topic, publishers)
            elif any(
                qos_check_compatible(publisher.qos_profile, topic.subscription.qos_profile)[0]
                == QoSCompatibility.ERROR
                for publisher in publishers
            ):
                self.get_logger().info(
                    f'resubscribing to {name} with a QoS all its publishers serve'
                )
                self._subscribe(name, topic, publishers)

    def _subscribe(
        self, name: str, topic: _Topic, publishers: Sequence[TopicEndpointInfo]
    ) -> None:
        if topic.message_class is None:
            try:
                topic.message_class = message_class(topic.msgtype)
            except BagError as err:
                self.get_logger().warn(f'not recording {name}: {err}')
                topic.skipped = True
                return
            if publishers:
                self._enter_bag(name, topic, publishers)
            if topic.skipped:
                return
        if topic.subscription is not None:
            self.destroy_subscription(topic.subscription)
        default = BEST_EFFORT_RECORDING if name in self._best_effort else RELIABLE_RECORDING
        topic.subscription = self.create_subscription(
            topic.message_class,
            name,
            functools.partial(self._receive, name),
            recording_qos(publishers) if publishers else default,
            raw=True,
        )

    def _enter_bag(
        self, name: str, topic: _Topic, publishers: Sequence[TopicEndpointInfo]
    ) -> None:
        """Add ``topic`` to the bag with its publishers' QoS, then write what was held back for
        it."""
        try:
            self._recording.add_topic(
                name, topic.msgtype, [bag_qos(publisher.qos_profile) for publisher in publishers]
            )
        except BagError as err:
            self.get_logger().warn(f'not recording {name}: {err}')
            topic.skipped = True
            if topic.subscription is not None:
                self.destroy_subscription(topic.subscription)
                topic.subscription = None
            return
        topic.in_bag = True
        self.get_logger().info(f'recording {name} ({topic.msgtype})')
        held, topic.held = topic.held, []
        for message in held:
            self._recording.receive(name, *message)

    def _receive(self, name: str, data: bytes, info: dict[str, Any]) -> None:
        """Hand one serialized message to the bag, stamped with its arrival (or the ROS clock under
        sim time) and its publisher's send time; held back while the topic's publishers are
        unknown."""
        topic = self._topics[name]
        clock = self.get_clock()
        received_ns = info.get('received_timestamp') or 0
        stamp_ns = (
            clock.now().nanoseconds if clock.ros_time_is_active or not received_ns else received_ns
        )
        sequence = info.get('publication_sequence_number') if topic.single_publisher else None
        message = (data, stamp_ns, sequence, info.get('source_timestamp') or None)
        if (
            not topic.in_bag
            and not topic.skipped
            and (publishers := self.get_publishers_info_by_topic(name))
        ):
            topic.single_publisher = len(publishers) == 1
            self._enter_bag(name, topic, publishers)
        if topic.in_bag:
            self._recording.receive(name, *message)
        elif not topic.skipped:
            topic.held.append(message)


def _drain(executor: SingleThreadedExecutor, recorder: BagRecorder) -> None:
    """Take what the middleware holds already: spin without waiting until a few spins bring no
    message."""
    idle = 0
    while idle < DRAIN_IDLE_SPINS:
        before = recorder.received
        executor.spin_once(timeout_sec=0.0)
        idle = idle + 1 if recorder.received == before else 0


def record(*, args: Sequence[str] | None = None, **recorder_kwargs: Any) -> tuple[TopicStats, ...]:
    """Record with a ``BagRecorder(**recorder_kwargs)`` until SIGINT or SIGTERM, then close the
    bag.

    The signals only request the stop: spinning ends normally, what the middleware already holds is
    taken, and the bag is finalised outside any exception path. A failed write ends the recording
    too: once its ERROR status reached the subscribers (or FAILURE_REPORT_TIMEOUT_S passed), the
    bag is closed as it is and closing raises the BagError.
    """
    context = rclpy.Context()
    with stop_signals() as stop:
        try:
            rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
            executor = SingleThreadedExecutor(context=context)
            recorder = BagRecorder(context=context, **recorder_kwargs)
            try:
                executor.add_node(recorder)
                while not stop.is_set() and recorder.failed is None:
                    executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
                if recorder.failed is None:
                    _drain(executor, recorder)
                else:
                    recorder.wait_for_diagnostics_delivered(FAILURE_REPORT_TIMEOUT_S)
            finally:
                executor.shutdown()
                recorder.destroy_node()  # closes the bag
        finally:
            rclpy.try_shutdown(context=context)
    return recorder.stats()


def main(args: Sequence[str] | None = None) -> int:
    """``bag_recorder [--ros-args -p output:=BAG -p storage:=sqlite3 -p compress:=true -p
    topics:="[a, b]" -p regex:=RE -p exclude_regex:=RE -p max_bag_duration:=S -p max_bag_size:=B
    -p max_queue_bytes:=N -r __ns:=/cell]``; exits 1 with one line if the bag cannot be
    written."""
    # record() sets its own handlers and puts these back: signals after it closed the bag do
    # nothing
    ignore_stop_signals()
    try:
        stats = record(args=args)
    except (BagError, ParameterException) as err:
        print(f'bag_recorder: {err}', file=sys.stderr)
        return 1
    print(format_stats(stats))
    return 0


if __name__ == '__main__':
    sys.exit(main())
