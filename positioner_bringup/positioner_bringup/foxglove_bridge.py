"""The core of ``positioner foxglove``: which ROS topics become Foxglove channels, the schema of
each, and which channels a Foxglove client watches. No rclpy: the node
(:mod:`positioner_bringup.foxglove_node`) feeds it the graph and the clients' subscriptions, and
subscribes to exactly the topics :meth:`ChannelBook.watched` names.

The channels carry the ROS messages as they travel, CDR bytes (``cdr``), each with its ROS 2 schema
(``ros2msg``: the definition text with its dependencies), the very definitions a bag of this
project stores (:mod:`positioner_bags.typestore`), so that the Foxglove app decodes a live cell as
it decodes its bag.

The Foxglove SDK calls its listener from threads of its own while the node's executor reads the
book, so every method of :class:`ChannelBook` takes its lock; none of them blocks on anything but
that lock.
"""

from __future__ import annotations

import ipaddress
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field

from foxglove import Schema

from positioner_bags import BagError
from positioner_bags.typestore import definition, definition_encoding, ensure_type
from positioner_bringup.errors import BridgeError
from positioner_runtime.names import DIAGNOSTICS_TOPIC

__all__ = [
    'DEFAULT_HOST',
    'DEFAULT_PORT',
    'MESSAGE_ENCODING',
    'TOO_MANY_CALLS',
    'CallSlots',
    'ChannelBook',
    'SchemaBook',
    'coerce_parameter_value',
    'exposure_warning',
    'in_namespace',
    'is_stream',
    'parameter_name',
    'services_to_bridge',
    'split_parameter_name',
    'topics_to_advertise',
]

#: The loopback address: only this machine's users see the plant.
DEFAULT_HOST = '127.0.0.1'
#: The port the Foxglove app's "Open connection" proposes.
DEFAULT_PORT = 8765
#: What the channels carry: the serialized ROS message, unchanged.
MESSAGE_ENCODING = 'cdr'
#: The separator of a Foxglove parameter's name: ``<node>.<parameter>``, as foxglove_bridge names
#: a ROS 2 node's parameters.
PARAMETER_SEPARATOR = '.'
#: The refusal of a request over the bound of those in flight.
TOO_MANY_CALLS = 'too many requests at once'


def exposure_warning(host: str, allow_writes: bool) -> str:
    """What to tell the user who binds the server to ``host``: '' on a loopback address; else
    that anyone who reaches the address sees the plant (and, with ``allow_writes``, writes to it).
    BridgeError for a host that is no address (a name would hide where it binds)."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError as err:
        raise BridgeError(f'--host {host!r} is not an IP address (e.g. 127.0.0.1)') from err
    if address.is_loopback:
        return ''
    writes = (
        ' and, with --allow-writes, set its parameters and run its autotune and signature'
        if allow_writes
        else ''
    )
    return (
        f'warning: the Foxglove server listens on {host}: anyone who can reach that address sees '
        f'the plant{writes}; the server has no authentication (docs/security.md)'
    )


def in_namespace(topic: str, namespace: str) -> bool:
    """Whether ``topic`` (absolute) is one ``positioner foxglove -n namespace`` shows: under the
    namespace, or the global ``/diagnostics`` that every cell's nodes publish on."""
    prefix = '/' + namespace.strip('/')
    if prefix == '/' or topic == DIAGNOSTICS_TOPIC:
        return True
    return topic.startswith(prefix + '/')


def topics_to_advertise(
    names_and_types: Iterable[tuple[str, Iterable[str]]], namespace: str
) -> dict[str, str]:
    """topic -> type of the graph's topics in ``namespace`` that have one type (a topic on which
    publishers disagree has no one schema to decode it with)."""
    chosen = {}
    for topic, types in names_and_types:
        types = list(types)
        if len(types) == 1 and in_namespace(topic, namespace):
            chosen[topic] = types[0]
    return chosen


def is_stream(topic: str, streams: Iterable[str]) -> bool:
    """Whether ``topic`` is one of a cell's ``streams`` (relative names: the 400 Hz state and
    drive) in any namespace, which take the sensor-data QoS."""
    return any(topic == f'/{stream}' or topic.endswith(f'/{stream}') for stream in streams)


def services_to_bridge(
    names_and_types: Iterable[tuple[str, Iterable[str]]],
    namespace: str,
    wanted: Mapping[str, str],
) -> dict[str, str]:
    """service -> type of the graph's services in ``namespace`` that are one of the cell's
    ``wanted`` (relative name -> type: the autotune, the signature and its cancel), in any cell's
    namespace under it."""
    chosen = {}
    for service, types in names_and_types:
        for relative, srvtype in wanted.items():
            if (
                (service == f'/{relative}' or service.endswith(f'/{relative}'))
                and list(types) == [srvtype]
                and in_namespace(service, namespace)
            ):
                chosen[service] = srvtype
    return chosen


class SchemaBook:
    """The Foxglove schema of each ROS type, from the bags' type store, made once per type.

    A type the store cannot define (an interface package not installed here) has no schema:
    :meth:`schema` answers None and :attr:`undefined` keeps why, for the one warning the node
    prints."""

    def __init__(self, store) -> None:
        self._store = store
        self._schemas: dict[str, Schema | None] = {}
        self.undefined: dict[str, str] = {}

    def schema(self, msgtype: str) -> Schema | None:
        if msgtype not in self._schemas:
            try:
                ensure_type(self._store, msgtype)
                text = definition(self._store, msgtype)
            except BagError as err:
                self.undefined[msgtype] = str(err)
                self._schemas[msgtype] = None
            else:
                self._schemas[msgtype] = Schema(
                    name=msgtype, encoding=definition_encoding(msgtype), data=text.encode()
                )
        return self._schemas[msgtype]


@dataclass
class _Advertised:
    """One channel: its ROS topic's type, the SDK channel, and the clients that subscribed."""

    msgtype: str
    channel: object
    clients: set[int] = field(default_factory=set)


class ChannelBook:
    """The channels of the advertised topics and the clients that watch each.

    ``open_channel(topic, schema)`` makes the SDK channel (a ``foxglove.Channel`` with the cdr
    encoding: the node's; a test passes its own); a channel is closed (unadvertised) by its
    ``close()``. A topic that changes type gets a new channel.
    """

    def __init__(self, schemas: SchemaBook, open_channel: Callable[[str, Schema], object]) -> None:
        self.schemas, self._open = schemas, open_channel
        self._lock = threading.Lock()
        self._topics: dict[str, _Advertised] = {}
        self._by_channel: dict[int, str] = {}

    def update(self, topics: Mapping[str, str]) -> None:
        """Advertise ``topics`` (topic -> type) as they are now: open a channel for each new one
        with a schema, close those gone (or changed type)."""
        with self._lock:
            for topic in list(self._topics):
                if topics.get(topic) != self._topics[topic].msgtype:
                    self._close(topic)
            for topic, msgtype in topics.items():
                if topic in self._topics:
                    continue
                schema = self.schemas.schema(msgtype)
                if schema is None:
                    continue
                channel = self._open(topic, schema)
                self._topics[topic] = _Advertised(msgtype, channel)
                self._by_channel[channel.id()] = topic

    def close(self) -> None:
        """Close every channel."""
        with self._lock:
            for topic in list(self._topics):
                self._close(topic)

    def _close(self, topic: str) -> None:
        advertised = self._topics.pop(topic)
        self._by_channel.pop(advertised.channel.id(), None)
        advertised.channel.close()

    def subscribe(self, client: int, channel_id: int) -> None:
        """A client subscribed to a channel (the SDK's ``on_subscribe``)."""
        with self._lock:
            topic = self._by_channel.get(channel_id)
            if topic is not None:
                self._topics[topic].clients.add(client)

    def unsubscribe(self, client: int, channel_id: int) -> None:
        """A client unsubscribed, left, or the channel was closed (the SDK's
        ``on_unsubscribe``)."""
        with self._lock:
            topic = self._by_channel.get(channel_id)
            if topic is not None:
                self._topics[topic].clients.discard(client)

    def advertised(self) -> dict[str, str]:
        """topic -> type of every channel."""
        with self._lock:
            return {topic: a.msgtype for topic, a in self._topics.items()}

    def watched(self) -> dict[str, str]:
        """topic -> type of the channels some client subscribes to: the ROS subscriptions to
        hold."""
        with self._lock:
            return {topic: a.msgtype for topic, a in self._topics.items() if a.clients}

    def channel(self, topic: str):
        """The SDK channel of ``topic``, or None."""
        with self._lock:
            advertised = self._topics.get(topic)
            return None if advertised is None else advertised.channel


class CallSlots:
    """The bound of the clients' requests in flight at once (service calls and parameter
    requests, each on a thread of the SDK's): one more is refused at once, never queued, so that
    a client cannot pile calls up. A slot is given back however its request ends (an answer, an
    error, a timeout), whether or not its client is still there."""

    def __init__(self, limit: int) -> None:
        self._free = threading.BoundedSemaphore(limit)

    @contextmanager
    def slot(self) -> Iterator[None]:
        """Hold a slot for the ``with`` block; BridgeError(TOO_MANY_CALLS) if none is free."""
        if not self._free.acquire(blocking=False):
            raise BridgeError(TOO_MANY_CALLS)
        try:
            yield
        finally:
            self._free.release()


def parameter_name(node: str, name: str) -> str:
    """The Foxglove name of parameter ``name`` of ``node`` (its full name, ``/ns/node``)."""
    return f'{node}{PARAMETER_SEPARATOR}{name}'


def split_parameter_name(full_name: str) -> tuple[str, str]:
    """(node, parameter) of a Foxglove parameter name; BridgeError if it names no node."""
    node, separator, name = full_name.partition(PARAMETER_SEPARATOR)
    if not separator or not node.startswith('/') or not name:
        raise BridgeError(f'parameter {full_name!r} is not <node>{PARAMETER_SEPARATOR}<name>')
    return node, name


def coerce_parameter_value(value: object, current: object) -> object:
    """``value`` as a client sent it, of the type of the parameter's ``current`` value where JSON
    lost it: a whole float arrives as an int, and a ROS node refuses an int for a double."""
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if (
        isinstance(current, list)
        and current
        and isinstance(current[0], float)
        and isinstance(value, list)
    ):
        return [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    return value
