"""The QoS of a cell's 400 Hz streams, ``actuator/state`` and ``actuator/drive``, for every writer
and reader.

Sensor data (best effort, keep last 5): a lost sample is superseded 2.5 ms later, and a reliable
writer would keep the middleware busy with heartbeats (docs/performance.md, "Costs per message"). A
reliable reader (a ``QoSProfile(depth=10)``) matches neither stream.
"""

from __future__ import annotations

from rclpy.qos import qos_profile_sensor_data

STREAM_QOS = qos_profile_sensor_data
