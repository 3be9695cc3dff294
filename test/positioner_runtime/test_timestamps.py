"""`positioner_runtime.timestamps`: a stamp in seconds and nanoseconds, and how far it lies from
the receiver's clock."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from positioner_runtime.timestamps import (
    STAMP_TOLERANCE_RANGE_S,
    STAMP_TOLERANCE_S,
    plausible_stamp,
    stamp_ns,
    stamp_offset_s,
    stamp_s,
)


@dataclass
class Stamp:
    sec: int
    nanosec: int


def test_a_stamp_in_seconds_and_exactly_in_nanoseconds():
    stamp = Stamp(1_700_000_000, 123_456_789)
    assert stamp_ns(stamp) == 1_700_000_000_123_456_789
    assert stamp_s(stamp) == pytest.approx(1_700_000_000.123456789, abs=1e-6)


def test_a_stamp_days_ahead_or_behind_is_implausible_and_a_real_cells_lag_is_not():
    now_ns = 1_700_000_000 * 10**9
    eleven_days_ahead = Stamp(1_700_000_000 + 11 * 86400, 0)
    offset_s = stamp_offset_s(eleven_days_ahead, now_ns)
    assert offset_s == pytest.approx(11 * 86400.0)
    assert not plausible_stamp(offset_s, STAMP_TOLERANCE_S)
    assert not plausible_stamp(-offset_s, STAMP_TOLERANCE_S)  # behind as well
    # a catch-up after a 1 s stall, a few ms of transport, a sim-time clock a period behind
    for lag_s in (-1.0, -0.003, 0.0025):
        late = Stamp(1_700_000_000 + int(lag_s // 1), round((lag_s % 1) * 1e9))
        assert plausible_stamp(stamp_offset_s(late, now_ns), STAMP_TOLERANCE_S)
    assert not plausible_stamp(float('nan'), STAMP_TOLERANCE_S)
    low_s, high_s = STAMP_TOLERANCE_RANGE_S
    assert low_s < STAMP_TOLERANCE_S < high_s < 11 * 86400.0
