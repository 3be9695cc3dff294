"""The foxglove_bridge node: a Foxglove WebSocket server (the Foxglove SDK's) that is an rclpy
node, so that the Foxglove app sees a running cell without the C++ foxglove_bridge.

It only wires (the bookkeeping is :mod:`positioner_bringup.foxglove_bridge`): a timer advertises
the graph's topics as channels as they come and go; another holds a raw subscription (the CDR
bytes, forwarded unchanged) to exactly the topics some Foxglove client subscribes to, so the
400 Hz streams cost nothing while nobody watches. Both run on the node's executor: the SDK's
listener, called from the SDK's threads, only records who subscribed.

The parameters of the nodes in scope are shown (Foxglove's Parameters capability, through each
node's parameter services). Writes, parameter sets and the autotune, signature and cancel
services, are exposed only with ``allow_writes``; a set a node refuses (write protection) comes
back unchanged, its reason sent to the clients as a status message. The SDK runs each service
handler on a thread of its blocking pool, not on one that serves the WebSocket: a handler blocks
only itself on the ROS call, with a deadline, at most MAX_CONCURRENT_CALLS at once (CallSlots),
while the streams, the parameters and other calls go on. A client that leaves mid-call stops
nothing: the ROS call runs to its end, its answer is dropped and its slot given back.

Every buffer is bounded: the middleware keeps STREAM_QOS's 5 samples of a 400 Hz stream and
SUBSCRIPTION_DEPTH of any other topic, the SDK MESSAGE_BACKLOG messages per client (the oldest
dropped first).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

import foxglove
from foxglove import Schema
from foxglove.websocket import (
    Capability,
    MessageSchema,
    Parameter,
    Service,
    ServiceRequest,
    ServiceSchema,
    StatusLevel,
)
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter as RosParameter
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message, serialize_message

from positioner_bags import jazzy_typestore
from positioner_bringup.errors import BridgeError
from positioner_bringup.commands import TCP_PORT_RANGE
from positioner_bringup.foxglove_bridge import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    MESSAGE_ENCODING,
    CallSlots,
    ChannelBook,
    SchemaBook,
    coerce_parameter_value,
    exposure_warning,
    in_namespace,
    is_stream,
    parameter_name,
    services_to_bridge,
    split_parameter_name,
    topics_to_advertise,
)
from positioner_bringup.recorder_node import BEST_EFFORT_TOPICS, message_class, recording_qos
from positioner_runtime.names import (
    AUTOTUNE,
    FOXGLOVE_NODE,
    SIGNATURE_CANCEL_SERVICE,
    SIGNATURE_SERVICE,
)
from positioner_runtime.node_main import run_node
from positioner_runtime.streams import STREAM_QOS

#: How often the graph is searched for topics, services and nodes that came or went.
DISCOVERY_PERIOD_S = 0.5
#: How often the ROS subscriptions are matched to the clients' (the delay of a first message).
SUBSCRIBE_PERIOD_S = 0.05
#: What the middleware keeps of a topic other than the 400 Hz streams while the executor is busy.
SUBSCRIPTION_DEPTH = 10
#: Messages the SDK queues per client before it drops the oldest: 2.5 s of the 400 Hz state.
MESSAGE_BACKLOG = 1024
#: A parameter service's answer (list, get, set) is awaited this long.
PARAMETER_TIMEOUT_S = 3.0
#: An autotune or signature runs for 20-80 s (docs/algorithm.md); its call is awaited this long.
SERVICE_TIMEOUT_S = 300.0
#: Service calls and parameter requests in flight at once; one more is refused at once.
MAX_CONCURRENT_CALLS = 4
#: The cell's services a client may call with allow_writes: relative name -> type.
BRIDGED_SERVICES = {
    AUTOTUNE: 'positioner_msgs/srv/Autotune',
    SIGNATURE_SERVICE: 'positioner_msgs/srv/Signature',
    SIGNATURE_CANCEL_SERVICE: 'std_srvs/srv/Trigger',
}
#: The reason of every write refused without allow_writes.
READ_ONLY_REASON = 'positioner foxglove was started without --allow-writes: it shows, never writes'


def wait_future(future, timeout_s: float, what: str):
    """The result of an rclpy future another thread's executor completes; BridgeError on
    timeout."""
    done = threading.Event()
    future.add_done_callback(lambda _future: done.set())
    if not done.wait(timeout_s):
        future.cancel()
        raise BridgeError(f'{what}: no answer within {timeout_s:g} s')
    return future.result()


class _Listener:
    """The SDK's ServerListener: subscriptions go to the book, parameters to the node."""

    def __init__(self, bridge: FoxgloveBridge) -> None:
        self._bridge = bridge

    def on_subscribe(self, client, channel) -> None:
        self._bridge.book.subscribe(client.id, channel.id)

    def on_unsubscribe(self, client, channel) -> None:
        self._bridge.book.unsubscribe(client.id, channel.id)

    def on_get_parameters(self, client, param_names, request_id=None) -> list[Parameter]:
        return self._bridge.guarded(lambda: self._bridge.get_parameters(param_names), [])

    def on_set_parameters(self, client, parameters, request_id=None) -> list[Parameter]:
        return self._bridge.guarded(lambda: self._bridge.set_parameters(parameters), [])


class FoxgloveBridge(Node):
    """The Foxglove server of the topics in ``namespace`` ('' = the whole domain) on ``host``:
    ``port``. Parameters (read-only, defaulting to the arguments): ``host``, ``port``,
    ``namespace``, ``allow_writes``."""

    def __init__(
        self,
        *,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        namespace: str = '',
        allow_writes: bool = False,
        **node_kwargs: Any,
    ) -> None:
        super().__init__(FOXGLOVE_NODE, **node_kwargs)

        def read_only(name: str, value: Any, description: str, **ranges: Any) -> Any:
            return self.declare_parameter(
                name,
                value,
                ParameterDescriptor(description=description, read_only=True, **ranges),
            ).value

        host = read_only('host', host, 'address the WebSocket server binds to')
        low, high = TCP_PORT_RANGE
        port = read_only(
            'port',
            port,
            'its port (0: any free one)',
            integer_range=[IntegerRange(from_value=low, to_value=high, step=1)],
        )
        self._namespace = read_only('namespace', namespace, "topics shown: '' = all")
        self._allow_writes = read_only(
            'allow_writes', allow_writes, 'let clients set parameters and call the services'
        )
        warning = exposure_warning(host, self._allow_writes)
        if warning:
            self.get_logger().warning(warning)
        self.book = ChannelBook(SchemaBook(jazzy_typestore()), self._open_channel)
        self._foxglove_context = foxglove.Context()
        self._calls = CallSlots(MAX_CONCURRENT_CALLS)
        self._watching: dict[str, Any] = {}
        self._parameter_clients: dict[str, AsyncParameterClient] = {}
        self._service_clients: dict[str, Any] = {}
        self._warned_types: set[str] = set()
        capabilities = [Capability.Parameters]
        if self._allow_writes:
            capabilities.append(Capability.Services)
        try:
            self.server = foxglove.start_server(
                name=self.get_fully_qualified_name(),
                host=host,
                port=port,
                capabilities=capabilities,
                server_listener=_Listener(self),
                supported_encodings=[MESSAGE_ENCODING],
                context=self._foxglove_context,
                message_backlog_size=MESSAGE_BACKLOG,
            )
        except RuntimeError as err:  # the port taken, the address not this machine's
            raise BridgeError(f'cannot listen on {host}:{port}: {err}') from err
        self.get_logger().info(
            f'Foxglove server on ws://{host}:{self.server.port} showing '
            f"{self._namespace or 'the whole domain'}"
            + (', writes allowed' if self._allow_writes else ', read only')
        )
        self._discover()
        self._discovery_timer = self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self._subscribe_timer = self.create_timer(SUBSCRIBE_PERIOD_S, self._match_subscriptions)

    def destroy_node(self) -> None:
        self.server.stop()
        self.book.close()
        super().destroy_node()

    # --- topics -----------------------------------------------------------------------------
    def _open_channel(self, topic: str, schema: Schema) -> foxglove.Channel:
        return foxglove.Channel(
            topic, schema=schema, message_encoding=MESSAGE_ENCODING, context=self._foxglove_context
        )

    def _discover(self) -> None:
        """Advertise the topics (and, with writes, the services) of the graph as they are now."""
        self.book.update(topics_to_advertise(self.get_topic_names_and_types(), self._namespace))
        for msgtype, reason in self.book.schemas.undefined.items():
            if msgtype not in self._warned_types:
                self._warned_types.add(msgtype)
                self.get_logger().warning(f'not shown, no schema for {msgtype}: {reason}')
        self._discover_parameter_nodes()
        if self._allow_writes:
            self._discover_services()

    def _match_subscriptions(self) -> None:
        """Hold a ROS subscription to exactly the topics some client watches."""
        watched = self.book.watched()
        for topic in list(self._watching):
            if topic not in watched:
                self.destroy_subscription(self._watching.pop(topic))
        for topic, msgtype in watched.items():
            if topic in self._watching:
                continue
            qos = (
                STREAM_QOS
                if is_stream(topic, BEST_EFFORT_TOPICS)
                else recording_qos(self.get_publishers_info_by_topic(topic), SUBSCRIPTION_DEPTH)
            )
            channel = self.book.channel(topic)
            self._watching[topic] = self.create_subscription(
                message_class(msgtype),
                topic,
                lambda data, channel=channel: channel.log(data, log_time=time.time_ns()),
                qos,
                raw=True,
            )

    # --- parameters ---------------------------------------------------------------------------
    def _discover_parameter_nodes(self) -> None:
        """A parameter client for each visible node in scope but this one."""
        own = self.get_fully_qualified_name()
        found = set()
        for name, namespace in self.get_node_names_and_namespaces():
            full = f"{namespace.rstrip('/')}/{name}"
            if name.startswith('_') or full == own or not in_namespace(full, self._namespace):
                continue
            found.add(full)
            if full not in self._parameter_clients:
                self._parameter_clients[full] = AsyncParameterClient(self, full)
        for gone in set(self._parameter_clients) - found:
            self._parameter_clients.pop(gone).destroy()  # its node left the graph

    def guarded(self, request, refused):
        """``request()``, within the bound of calls at once; ``refused`` (and a status to the
        clients) when over it or when the request fails."""
        try:
            with self._calls.slot():
                return request()
        except BridgeError as err:
            self.server.publish_status(str(err), StatusLevel.Warning)
            return refused

    def _node_values(self, node: str, names: Sequence[str]) -> dict[str, object]:
        """name -> value of ``node``'s parameters ``names`` (all of them if empty)."""
        client = self._parameter_clients.get(node)
        if client is None:
            raise BridgeError(f'no node {node} in scope')
        if not names:
            listed = wait_future(
                client.list_parameters(), PARAMETER_TIMEOUT_S, f'{node} list_parameters'
            )
            names = sorted(listed.result.names)
        response = wait_future(
            client.get_parameters(list(names)), PARAMETER_TIMEOUT_S, f'{node} get_parameters'
        )
        return {
            name: parameter_value_to_python(value) for name, value in zip(names, response.values)
        }

    def get_parameters(self, full_names: Sequence[str]) -> list[Parameter]:
        """The named parameters (``<node>.<name>``), or every parameter of every node in scope."""
        wanted: dict[str, list[str]] = {}
        for full_name in full_names:
            node, name = split_parameter_name(full_name)
            wanted.setdefault(node, []).append(name)
        nodes = wanted or {node: [] for node in list(self._parameter_clients)}
        parameters = []
        for node, names in nodes.items():
            values = self._node_values(node, names)
            parameters += [
                Parameter(parameter_name(node, name), value=value)
                for name, value in values.items()
                if value is not None
            ]
        return parameters

    def set_parameters(self, parameters: Sequence[Parameter]) -> list[Parameter]:
        """Set each parameter on its node; a refused one (a write-protected node, or no
        allow_writes) is reported as a status with its reason. The values after the set."""
        if not self._allow_writes:
            raise BridgeError(READ_ONLY_REASON)
        by_node: dict[str, dict[str, object]] = {}
        for parameter in parameters:
            node, name = split_parameter_name(parameter.name)
            by_node.setdefault(node, {})[name] = parameter.get_value()
        for node, values in by_node.items():
            current = self._node_values(node, list(values))
            ros = [
                RosParameter(name, value=coerce_parameter_value(value, current[name]))
                for name, value in values.items()
            ]
            response = wait_future(
                self._parameter_clients[node].set_parameters(ros),
                PARAMETER_TIMEOUT_S,
                f'{node} set_parameters',
            )
            for parameter, result in zip(ros, response.results):
                if not result.successful:
                    self.server.publish_status(
                        f'{parameter_name(node, parameter.name)} not set: {result.reason}',
                        StatusLevel.Warning,
                    )
        return self.get_parameters([p.name for p in parameters])

    # --- services -----------------------------------------------------------------------------
    def _discover_services(self) -> None:
        """Offer the cell's autotune, signature and cancel services as they come and go."""
        found = services_to_bridge(
            self.get_service_names_and_types(), self._namespace, BRIDGED_SERVICES
        )
        gone = [name for name in self._service_clients if name not in found]
        if gone:
            self.server.remove_services(gone)
            for name in gone:
                self.destroy_client(self._service_clients.pop(name))
        new = []
        for name, srvtype in found.items():
            if name not in self._service_clients:
                srv_class = message_class(srvtype)
                self._service_clients[name] = self.create_client(srv_class, name)
                new.append(self._service(name, srvtype, srv_class))
        if new:
            self.server.add_services(new)

    def _service(self, name: str, srvtype: str, srv_class) -> Service:
        schemas = self.book.schemas

        def part(kind: str) -> MessageSchema:
            return MessageSchema(
                encoding=MESSAGE_ENCODING, schema=schemas.schema(f'{srvtype}_{kind}')
            )

        def handle(request: ServiceRequest) -> bytes:
            if request.encoding != MESSAGE_ENCODING:
                raise BridgeError(f'{name} takes {MESSAGE_ENCODING}, not {request.encoding!r}')
            with self._calls.slot():
                message = deserialize_message(request.payload, srv_class.Request)
                future = self._service_clients[name].call_async(message)
                return serialize_message(wait_future(future, SERVICE_TIMEOUT_S, name))

        return Service(
            name,
            schema=ServiceSchema(srvtype, request=part('Request'), response=part('Response')),
            handler=handle,
        )


def main(argv: Sequence[str] | None = None) -> int:
    """``foxglove_bridge --ros-args -p host:=... -p port:=... -p namespace:=...``, as ``positioner
    cell --foxglove`` starts it beside a cell."""
    return run_node(FoxgloveBridge, argv, errors=(BridgeError,))
