"""A subscription that its owner polls from its own thread, instead of an executor calling it back.

At 400 Hz an executor subscription wakes the executor's thread for every message besides Fast DDS's
own receive thread; taking the messages from a thread that runs anyway (the simulator's sensor
clock) costs a fraction of that (docs/performance.md, "Costs per message"). The subscription is a
normal one of the node (``ros2 topic info -v`` lists it under the node), created through the same
binding as ``Node.create_subscription``; it is only not registered with the node's executors, so
nothing calls back, and it must be destroyed with :meth:`destroy` before the node.
"""

from __future__ import annotations

from typing import Any, Generic, TypeVar

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_is_valid_msg_type

MessageT = TypeVar('MessageT')


class PolledSubscription(Generic[MessageT]):
    """Messages of ``topic`` (resolved in the node's namespace) taken on demand, oldest first."""

    def __init__(self, node: Node, msg_type: type[MessageT], topic: str, qos: QoSProfile) -> None:
        check_is_valid_msg_type(msg_type)  # also loads the type support the binding needs
        self._msg_type = msg_type
        self.topic = node.resolve_topic_name(topic)
        with node.handle:
            self._handle: Any = _rclpy.Subscription(
                node.handle, msg_type, self.topic, qos.get_c_qos_profile()
            )

    def take(self) -> MessageT | None:
        """The oldest message not yet taken, or None."""
        taken = self.take_with_info()
        return None if taken is None else taken[0]

    def take_with_info(self) -> tuple[MessageT, dict[str, int]] | None:
        """The oldest message not yet taken and its message info (``source_timestamp``,
        ``received_timestamp``: ns of the system clock when it was sent and when the transport had
        it), or None."""
        return self._handle.take_message(self._msg_type, False)

    def take_serialized(self) -> bytes | None:
        """The oldest message not yet taken as the middleware's bytes (CDR), or None: no rclpy
        message conversion, for a reader that decodes them itself
        (:mod:`positioner_runtime.cdr`)."""
        taken = self._handle.take_message(self._msg_type, True)
        return None if taken is None else taken[0]

    def take_all(self) -> list[MessageT]:
        """Every message not yet taken, oldest first."""
        messages = []
        while (message := self.take()) is not None:
            messages.append(message)
        return messages

    def destroy(self) -> None:
        self._handle.destroy_when_not_in_use()
