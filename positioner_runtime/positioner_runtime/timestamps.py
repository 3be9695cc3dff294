"""The one conversion of a header stamp to seconds.

The live nodes (the autotune timing Algorithm 1, the controller feeding its diagnostics) and the
offline analysis of a bag (identification, the diagnostics replay) go by the stamps of
``actuator/state``; live and replayed results agree only if all turn a stamp into seconds alike, so
all call this. It needs no rclpy: rclpy's and rosbags' messages both fit :class:`Stamp`.
"""

from __future__ import annotations

from typing import Protocol


class Stamp(Protocol):
    """builtin_interfaces/Time as rclpy and rosbags both give it."""

    sec: int
    nanosec: int


def stamp_s(stamp: Stamp) -> float:
    """``stamp`` in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9
