"""The one conversion of a header stamp to seconds.

The live autotune node and the bag analysis time Algorithm 1 by the stamps of ``actuator/state``;
their results agree only if both turn a stamp into seconds alike, so both call this.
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
