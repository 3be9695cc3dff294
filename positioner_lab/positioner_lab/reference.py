"""Reference figures of the paper that the suite is measured against."""
from __future__ import annotations

# Fig. 21: the overall tuning time is almost linear in the chamber volume, from about 20 s at the
# smallest chamber of Table 1 (0.063 dm3) to about 80 s at the largest (5.0 dm3).
FIG21_POINTS = ((0.063, 20.0), (5.0, 80.0))


def fig21_tuning_time_s(volume_dm3: float) -> float:
    """The tuning time Fig. 21's line gives for a chamber of ``volume_dm3`` (extrapolated linearly)."""
    (v0, t0), (v1, t1) = FIG21_POINTS
    return t0 + (t1 - t0) * (volume_dm3 - v0) / (v1 - v0)
