"""What tells a frozen travel sensor from a resting stem: the one rule of the autotune's identifier
and of the controller's diagnostics.

A resting stem read by a live sensor dithers over a few quantisation levels. A frozen sensor
repeats one value bit for bit. A run of identical readings counts as frozen only once it lasted a
time *and* held enough readings: a lossy link (best-effort samples on a loaded host) may deliver
only a few readings in that time, and a few readings of a quiet sensor can agree by chance. No
rclpy: the live nodes and the offline replays share it.
"""

from __future__ import annotations

import math

import numpy as np

#: Identical readings a run needs before it can be frozen: a sensor whose noise spans one
#: quantisation level or more repeats a value this often in a row with a negligible chance.
FROZEN_MIN_READINGS = 40
#: Identical readings after which a sensor that showed noise is suspected: nothing is judged on it
#: (a stem
#: at rest) until the run breaks or is frozen. A false suspicion only defers a decision by a few
#: samples.
SUSPECT_RUN_READINGS = 10


def shows_noise(readings_mm: np.ndarray) -> bool:
    """Readings that show sensor noise: three levels or more, and most consecutive readings
    differ."""
    return len(np.unique(readings_mm)) >= 3 and np.count_nonzero(np.diff(readings_mm)) >= 0.5 * (
        len(readings_mm) - 1
    )


class IdenticalRun:
    """The present run of bit-identical readings: its value, when it began and how many it
    holds."""

    def __init__(self) -> None:
        self.value = math.nan
        self.start_s = 0.0
        self.readings = 0

    def update(self, reading: float, t_s: float) -> None:
        if reading == self.value:
            self.readings += 1
        else:
            self.value, self.start_s, self.readings = reading, t_s, 1

    def lasted_s(self, t_s: float) -> float:
        return t_s - self.start_s

    def frozen(self, t_s: float, window_s: float) -> bool:
        """The run lasted ``window_s`` and holds at least FROZEN_MIN_READINGS readings."""
        return self.readings >= FROZEN_MIN_READINGS and self.lasted_s(t_s) >= window_s
