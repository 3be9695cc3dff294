"""A log that writes at most one line per period, for what a peer can make a node say at will.

A refused request or write is worth one line (who tried what, and why it was refused), but a peer
that sends hundreds a second must not fill the log or cost a line each: the first one of each
period is written, the rest are counted and the next line written says how many were left out.
rclpy's ``throttle_duration_sec`` drops them without a count, so the log would not show the flood.
No ROS import: it takes any ``emit(line)`` (a node's ``get_logger().warning``) and any clock.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

#: One line a second at most: enough to see who is refused, too few to cost anything.
DEFAULT_PERIOD_S = 1.0


class RateLimitedLog:
    """``log(message)``: ``emit`` it unless another went out less than ``period_s`` ago.

    Thread-safe (the autotune's requests run on a multi-threaded executor). ``count`` is every
    message offered, written or not, ``last`` the newest of them; a written line carries the number
    left out since the last line.
    """

    def __init__(
        self,
        emit: Callable[[str], object],
        period_s: float = DEFAULT_PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._emit, self._period_s, self._clock = emit, period_s, clock
        self._lock = threading.Lock()
        self._last_s: float | None = None
        self._left_out = 0
        self.count = 0
        self.last = ''

    def __call__(self, message: str) -> bool:
        """Log ``message`` or count it; whether it was written."""
        with self._lock:
            self.count += 1
            self.last = message
            now_s = self._clock()
            if self._last_s is not None and now_s - self._last_s < self._period_s:
                self._left_out += 1
                return False
            left_out, since_s = self._left_out, self._last_s
            self._left_out, self._last_s = 0, now_s
        if left_out:
            message += f' ({left_out} more not logged in the last {now_s - since_s:.1f} s)'
        self._emit(message)
        return True
