"""The samples of one experiment, stored for the detectors and the fits."""

from __future__ import annotations

import bisect
import math

import numpy as np

#: Fewest readings a detector or fit window must hold to judge anything.
MIN_WINDOW_SAMPLES = 8


class Trace:
    """The experiment's samples in growing arrays (amortised O(1) append, O(log n) look-up by
    time).

    The step machine looks samples up by time and averages a few of them for every new one, so
    those two are plain Python: for a handful of elements numpy's per-call cost (3 us a
    ``searchsorted``, 10 us a ``mean``) was most of the autotune's work on each 400 Hz sample.
    """

    def __init__(self) -> None:
        self._data = np.empty((3, 4096))
        self.n = 0

    def append(self, t_s: float, travel_mm: float, pressure_kpa: float) -> None:
        if self.n == self._data.shape[1]:
            self._data = np.concatenate((self._data, np.empty_like(self._data)), axis=1)
        self._data[:, self.n] = (t_s, travel_mm, pressure_kpa)
        self.n += 1

    @property
    def t(self) -> np.ndarray:
        return self._data[0, : self.n]

    @property
    def x(self) -> np.ndarray:
        return self._data[1, : self.n]

    @property
    def p_kpa(self) -> np.ndarray:
        return self._data[2, : self.n]

    def after(self, t_s: float) -> int:
        """Index of the first sample later than ``t_s``."""
        return bisect.bisect_right(self._data[0], t_s, 0, self.n)

    def trailing_mean(self, values: np.ndarray, t_s: float, window_s: float) -> float:
        """Mean of ``values`` (a row of this trace) over the ``window_s`` before ``t_s``, at least
        the last sample (nan before the first): summed in order, as numpy sums fewer than
        eight."""
        window = values[min(self.after(t_s - window_s), self.n - 1) :].tolist()
        return sum(window) / len(window) if window else math.nan
