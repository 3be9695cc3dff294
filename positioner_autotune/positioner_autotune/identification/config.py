"""The settings of an identification: thresholds, detector windows and time limits."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from positioner_autotune.errors import AutotuneError


@dataclass(frozen=True)
class IdentificationConfig:
    """Thresholds, detector settings and time limits of Algorithm 1 (fractions of x1..x2 are
    0..1)."""

    down_start_fraction: float = 0.95  # T_down timer starts here ...
    down_end_fraction: float = 0.35  # ... and stops here, while discharging
    up_start_fraction: float = 0.05  # charge starts here (step 6 -> 7) ...
    up_end_fraction: float = 0.65  # ... and the T_up timer stops here
    # quick: step 5 ends here, its 35 % crossing read off the fit
    quick_down_end_fraction: float = 0.65
    resolution_mm: float = 0.02  # floor under every noise estimate: sensor quantisation
    # The stem "moved" when it left its reference by more than this ...
    min_motion_mm: float = 0.1
    motion_noise_factor: float = 10.0  # ... or by this many noise standard deviations, if larger
    # "stopped": the window's line fit moves less than this many noise std
    settle_noise_factor: float = 2.0
    settle_fraction: float = 0.1  # settle window = this fraction of the time since onset ...
    settle_min_s: float = 0.1  # ... but at least this
    settle_max_s: float = 1.5  # ... and at most this
    quiet_s: float = 2.0  # step 2 without motion: the stem is discharged after this
    # ... and (pressure given) once the pressure moves less than this in quiet_s
    pressure_settled_kpa: float = 2.0
    crossing_filter_s: float = 0.01  # trailing mean that detects a threshold crossing
    crossing_fit_s: float = 0.01  # least half-width of the line fit that times a crossing
    min_range_mm: float = 2.0  # smallest acceptable |x2 - x1|
    # step 3: the charged stem must start moving within this
    motion_start_timeout_s: float = 20.0
    # steps 4-7: deadline = this times the duration they are scaled from ...
    timeout_factor: float = 8.0
    min_timeout_s: float = 5.0  # ... but at least this
    step_timeout_s: float = 180.0  # absolute cap of every step
    # bit-identical readings this long after noise was seen: the sensor is frozen
    frozen_window_s: float = 0.25
    supply_rise_kpa: float = 5.0  # on charge the chamber pressure must rise this much ...
    supply_check_s: float = 3.0  # ... within this (only checked when the pressure is given)
    # quick: a chamber at or below this gauge pressure is discharged ...
    empty_chamber_kpa: float = 2.0
    quick_quiet_s: float = 0.25  # ... and a stem that stays at rest this long is at x1
    # quick: longest settle window at x1 (at x2: settle_min_s at the end stop, which the chamber
    # pressure shows, else settle_max_s)
    quick_settle_max_s: float = 0.25
    ip_lag_s: float = 0.01  # quick: the positioner's I/P transducer, spool lag ...
    ip_dead_band: float = 0.02  # ... and overlap (of the drive range): its reversal delay
    # full: step 7's charge came late when it took effect more than this many sample periods ...
    late_charge_periods: float = 2.0
    # ... or this fraction of T_up, if longer, after its request ...
    late_charge_fraction: float = 0.04
    # ... or when more than this many periods of readings (or max_gap_fraction of T_up, if longer)
    # are missing where it took effect ...
    charge_gap_periods: float = 1.0
    late_charge_retries: int = 2  # ... and steps 6-7 are run again up to this many times
    max_gap_periods: float = 4.0  # a timed span may miss readings for this many periods ...
    # ... or this fraction of the time constant it times, if longer
    max_gap_fraction: float = 0.01

    def validate(self) -> None:
        """Raise :class:`AutotuneError` naming the first inconsistent value."""
        for field in fields(self):
            value = getattr(self, field.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise AutotuneError(
                    f'IdentificationConfig.{field.name} must be a finite number '
                    f'>= 0, got {value!r}'
                )
        if not 0 < self.up_start_fraction < self.down_end_fraction < self.down_start_fraction < 1:
            raise AutotuneError(
                'IdentificationConfig needs 0 < up_start_fraction < down_end_fraction < '
                'down_start_fraction < 1, '
                f'got {self.up_start_fraction}, {self.down_end_fraction}, '
                f'{self.down_start_fraction}'
            )
        if not self.down_end_fraction < self.quick_down_end_fraction < self.down_start_fraction:
            raise AutotuneError(
                'IdentificationConfig needs down_end_fraction < '
                'quick_down_end_fraction < '
                f'down_start_fraction, got {self.down_end_fraction}, '
                f'{self.quick_down_end_fraction}, {self.down_start_fraction}'
            )
        if not self.up_start_fraction < self.up_end_fraction < 1:
            raise AutotuneError(
                'IdentificationConfig needs up_start_fraction < up_end_fraction '
                f'< 1, got {self.up_start_fraction}, {self.up_end_fraction}'
            )
        if not self.ip_dead_band < 1:
            raise AutotuneError(
                f'IdentificationConfig.ip_dead_band must be < 1, got {self.ip_dead_band!r}'
            )
        if not 0 < self.settle_min_s <= self.settle_max_s:
            raise AutotuneError(
                'IdentificationConfig needs 0 < settle_min_s <= settle_max_s, '
                f'got {self.settle_min_s}, {self.settle_max_s}'
            )
        for name in (
            'resolution_mm',
            'settle_fraction',
            'quiet_s',
            'timeout_factor',
            'step_timeout_s',
            'motion_start_timeout_s',
            'frozen_window_s',
            'quick_quiet_s',
        ):
            if getattr(self, name) <= 0:
                raise AutotuneError(
                    f'IdentificationConfig.{name} must be > 0, got {getattr(self, name)!r}'
                )
