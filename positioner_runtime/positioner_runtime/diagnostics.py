"""One /diagnostics status of a node, as every node of the suite publishes it once a second."""

from __future__ import annotations

from collections.abc import Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile

from positioner_runtime.names import DIAGNOSTICS_TOPIC

#: Reliable keep-last: what diagnostic aggregators and `ros2 topic echo` subscribe with.
QOS = QoSProfile(depth=10)
PERIOD_S = 1.0
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def create_publisher(node: Node) -> Publisher:
    return node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QOS)


def publish(
    node: Node,
    publisher: Publisher,
    what: str,
    level: bytes,
    message: str,
    values: Mapping[str, object],
    hardware_id: str = '',
) -> None:
    """Publish one status named ``<node's full name>: <what>``, stamped with the node's clock."""
    name = node.get_fully_qualified_name()
    array = DiagnosticArray(
        status=[
            DiagnosticStatus(
                level=level,
                name=f'{name}: {what}',
                message=message,
                hardware_id=hardware_id or name,
                values=[KeyValue(key=key, value=str(value)) for key, value in values.items()],
            )
        ]
    )
    array.header.stamp = node.get_clock().now().to_msg()
    publisher.publish(array)


def values_of(status: DiagnosticStatus) -> dict[str, str]:
    """A status's key-value pairs as a dict, for readers (tests, benchmarks, tools) of what
    :func:`publish` sent."""
    return {pair.key: pair.value for pair in status.values}
