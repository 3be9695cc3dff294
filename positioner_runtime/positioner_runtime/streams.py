"""The QoS of a cell's 400 Hz streams, ``actuator/state`` and ``actuator/drive``, for every writer and reader.

Sensor data (best effort, keep last 5): a lost sample is superseded by the next one 2.5 ms later, and a
reliable writer keeps a timer thread of the middleware busy with heartbeats (1100 wake-ups a second in
a controller publishing a reliable drive, measured). A reliable reader (the default of ``ros2 topic
echo`` before it adapts, of a ``QoSProfile(depth=10)``) matches neither stream.
"""
from __future__ import annotations

from rclpy.qos import qos_profile_sensor_data

STREAM_QOS = qos_profile_sensor_data
