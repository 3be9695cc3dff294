"""The one conversion of a header stamp to seconds, and the check of a stamp against the
receiver's clock.

The live nodes (the autotune timing Algorithm 1, the controller feeding its diagnostics) and the
offline analysis of a bag (identification, the diagnostics replay) go by the stamps of
``actuator/state``; live and replayed results agree only if all turn a stamp into seconds alike, so
all call this. It needs no rclpy: rclpy's and rosbags' messages both fit :class:`Stamp`.

Any peer on the domain can publish ``actuator/state`` with any stamp, so a receiver that orders
samples by their stamps checks each against its own clock first (:func:`stamp_offset_s`): a sample
stamped further from it than a real cell can show is refused. What a real cell shows, here:

* transport and a loaded executor: milliseconds, a stalled receiver up to the length of the stall
  (its reader keeps only the newest few samples, so the backlog it finds is that recent);
* the simulator catching up after a stall of its own: each state of the lag goes out stamped with
  its instant, at most ``MAX_CATCH_UP_STEPS`` periods back (1 s at 400 Hz);
* simulated time: the states and the clock come from the same simulator, a state at most a few
  periods from the clock the receiver last took;
* several machines: their clock offset (milliseconds under NTP or PTP).

STAMP_TOLERANCE_S leaves a factor of five over the largest of these, and is still far below what a
forged stamp needs to matter: a stamp days ahead once blinded the diagnostics (every later sample
looked older than it).
"""

from __future__ import annotations

from typing import Protocol

STAMP_TOLERANCE_S = 5.0
"""The default of the controller's ``stamp_tolerance_s``: a sample stamped further than this
from the receiver's clock, ahead or behind, is refused."""
STAMP_TOLERANCE_RANGE_S = (0.05, 3600.0)
"""The range ``stamp_tolerance_s`` may take: from 20 periods at 400 Hz (the controller's stale
window) to an hour (machines whose clocks are not synchronised)."""


class Stamp(Protocol):
    """builtin_interfaces/Time as rclpy and rosbags both give it."""

    sec: int
    nanosec: int


def stamp_s(stamp: Stamp) -> float:
    """``stamp`` in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_ns(stamp: Stamp) -> int:
    """``stamp`` in nanoseconds, exactly."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def stamp_offset_s(stamp: Stamp, now_ns: int) -> float:
    """How far ``stamp`` lies ahead (> 0) or behind (< 0) of the receiver's clock, ``now_ns``."""
    return (stamp_ns(stamp) - now_ns) * 1e-9


def plausible_stamp(offset_s: float, tolerance_s: float) -> bool:
    """Whether a stamp ``offset_s`` from the receiver's clock is one a real cell can show."""
    return abs(offset_s) <= tolerance_s
