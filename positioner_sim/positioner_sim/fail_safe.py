"""Who drives the I/P: the controller's fresh drive, a leased forced source, or nobody (the fail
action).

A positioner's I/P is trusted because of what it does when its signal is lost: de-energised, it
vents the chamber and the spring takes the valve to its fail position. :class:`FailSafe` is that
rule and the bookkeeping of the forcing leases, on a clock its caller gives (``now_s``):

* a forced source (CHARGE, DISCHARGE, HOLD) is in force while its lease runs; the owner renews it
  within ``forcing_lease_s`` or it lapses back to CONTROLLER, counted, and the owner counts as
  lost;
* under CONTROLLER, a drive older than ``drive_timeout_s`` de-energises the I/P (FAIL_SAFE, counted
  as a trip) until the next fresh drive gives control back;
* a simulator never driven nor forced rests as the model starts, vented at the fail position under
  CONTROLLER with drive 0 (no trip: there was no signal to lose, and a controller may start a
  little after its simulator); the first drive or forcing arms the fail action. When a forced
  source ends (release or lapse) the controller gets one drive timeout from then on to drive.

The live simulator judges on :class:`ScheduleClock`, which leaves out the stalls of its own
process, and the virtual-time cell of ``positioner_lab`` on simulated time. No rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from positioner_sim.errors import SimError
from positioner_sim.model import DriveSource

#: Default drive timeout, 400 control periods at 400 Hz. A few periods would do on an idle host,
#: but a
#: loaded one starves a live controller far longer: two cells on this 2-core machine at load
#: average
#: 17 showed worst drive ages (per second, stalls of the simulator left out) of 0.11 s at p90, 0.26
#: s
#: at p99 and 0.43 s at most over 190 s (docs/safety.md). 1 s keeps a margin of 2.3 over that, and
#: a
#: dead controller's valve still starts for its fail position 1 s after the last drive.
DEFAULT_DRIVE_TIMEOUT_S = 1.0
DRIVE_TIMEOUT_RANGE_S = (0.01, 10.0)
#: Default lease of a forced source: an owner renewing every fifth of it (0.3 s) keeps it through a
#: starvation of 1.2 s (a loaded host starved a controller for 1.0 s at most, see
#: DEFAULT_DRIVE_TIMEOUT_S),
#: and a killed owner's forcing ends within 1.5 s (the issue asks for 3 s).
DEFAULT_FORCING_LEASE_S = 1.5
FORCING_LEASE_RANGE_S = (0.1, 60.0)
FORCED_SOURCES = frozenset({DriveSource.CHARGE, DriveSource.DISCHARGE, DriveSource.HOLD})


@dataclass(frozen=True)
class FailSafeSettings:
    """The two durations of the rule, seconds of the caller's clock."""

    drive_timeout_s: float = DEFAULT_DRIVE_TIMEOUT_S
    forcing_lease_s: float = DEFAULT_FORCING_LEASE_S

    def validate(self) -> FailSafeSettings:
        """Return self, or raise SimError naming each value out of its range."""
        problems = [
            f'{name}={value!r} must lie in [{lo:g}, {hi:g}] s'
            for name, value, (lo, hi) in (
                ('drive_timeout_s', self.drive_timeout_s, DRIVE_TIMEOUT_RANGE_S),
                ('forcing_lease_s', self.forcing_lease_s, FORCING_LEASE_RANGE_S),
            )
            if not (math.isfinite(value) and lo <= value <= hi)
        ]
        if problems:
            raise SimError('fail safe: ' + '; '.join(problems))
        return self


@dataclass(frozen=True)
class Lapse:
    """A forced source whose owner stopped renewing it, and when its lease ended."""

    source: DriveSource
    at_s: float


class FailSafe:
    """The drive source in force at each instant; see the module docstring."""

    def __init__(self, settings: FailSafeSettings = FailSafeSettings()) -> None:
        self.settings = settings.validate()
        self.trips = 0
        self.lapses = 0
        self.last_lapse: Lapse | None = None
        self.owner_lost = False  # a lease lapsed, until the next forcing or release
        self._forced: DriveSource | None = None
        self._lease_end_s = -math.inf
        self._armed = False
        self._last_drive_s = -math.inf
        self._grace_from_s = -math.inf
        self._source = DriveSource.CONTROLLER
        self._max_age_s = 0.0

    @property
    def forced(self) -> DriveSource | None:
        """The forced source whose lease ran at the last judgement, or None."""
        return self._forced

    def drive_received(self, now_s: float) -> None:
        """A fresh controller drive arrived at ``now_s``."""
        if (
            self._armed and self._forced is None
        ):  # (a drive arriving under a forced source is not judged)
            self._max_age_s = max(self._max_age_s, self.drive_age_s(now_s))
        self._armed = True
        self._last_drive_s = now_s

    def force(self, source: DriveSource, now_s: float) -> None:
        """Put ``source`` (CHARGE, DISCHARGE or HOLD) in force with a new lease from ``now_s``."""
        if source not in FORCED_SOURCES:
            raise SimError(f'{DriveSource(source).name} is not a forced source')
        self._forced, self._lease_end_s = (
            DriveSource(source),
            now_s + self.settings.forcing_lease_s,
        )
        self._armed, self.owner_lost = True, False
        self._source = self._forced

    def renew(self, now_s: float) -> DriveSource:
        """Extend the lease of the forced source to ``now_s + forcing_lease_s``; the source
        renewed. SimError when nothing is forced (never, released, or lapsed: then the owner lost
        it)."""
        self.source(now_s)  # a lease that ran out before this call lapsed first
        if self._forced is None:
            raise SimError(
                f'renew refused: nothing is forced (drive source {self._source.name}); '
                'a lapsed lease cannot be renewed, force again'
            )
        self._lease_end_s = now_s + self.settings.forcing_lease_s
        return self._forced

    def release(self, now_s: float) -> None:
        """End any forcing: the controller drives again, with one drive timeout from ``now_s``."""
        if self._forced is not None:
            self._grace_from_s = now_s
        self._forced, self.owner_lost = None, False
        self.source(now_s)

    def source(self, now_s: float) -> DriveSource:
        """The drive source in force at ``now_s``, counting lapses and trips as they happen."""
        if self._forced is not None and now_s > self._lease_end_s:
            self.lapses += 1
            self.last_lapse = Lapse(self._forced, self._lease_end_s)
            self.owner_lost = True
            self._forced, self._grace_from_s = None, now_s
        if self._forced is not None:
            source = self._forced
        elif self._armed and self.drive_age_s(now_s) > self.settings.drive_timeout_s:
            source = DriveSource.FAIL_SAFE
            if self._source is not DriveSource.FAIL_SAFE:
                self.trips += 1
        else:
            source = DriveSource.CONTROLLER
        self._source = source
        return source

    def drive_age_s(self, now_s: float) -> float:
        """Time since the last drive, or since the end of a forcing if later (0 before any)."""
        if not self._armed:
            return 0.0
        return max(0.0, now_s - max(self._last_drive_s, self._grace_from_s))

    def drive_lost_s(self, now_s: float) -> float:
        """How long the drive has been lost (the drive's age) while FAIL_SAFE, else 0."""
        return self.drive_age_s(now_s) if self._source is DriveSource.FAIL_SAFE else 0.0

    def lease_left_s(self, now_s: float) -> float:
        """Time left on the forcing lease, 0 when nothing is forced."""
        return max(0.0, self._lease_end_s - now_s) if self._forced is not None else 0.0

    def take_max_age_s(self, now_s: float) -> float:
        """The worst drive age judged since the last call (now's included), then start afresh: what
        the margin of ``drive_timeout_s`` is measured by."""
        worst = max(self._max_age_s, self.drive_age_s(now_s) if self._forced is None else 0.0)
        self._max_age_s = 0.0
        return worst


class ScheduleClock:
    """Seconds the simulator has run on its schedule: wall time less its own stalls, at most
    simulated time.

    A drive can only be late for states that went out. While the simulator's process stalls (an
    overloaded host: it then catches up to 1 s of states at once) no state goes out, so no
    controller can answer: the lateness of the sensor clock beyond one period is left out. And with
    a real-time factor below 1 the controller's periods are simulated ones: the clock then runs at
    simulated speed, so the timeout is never shorter than its value on either clock.
    """

    def __init__(self) -> None:
        self.now_s = 0.0
        self._wall_s: float | None = None

    def wake(
        self, wall_s: float, lateness_s: float, period_wall_s: float, real_time_factor: float
    ) -> float:
        """Advance to a wake-up of the sensor clock at monotonic ``wall_s``, ``lateness_s`` after
        its first state was due; the new time."""
        if self._wall_s is not None:
            stalled_s = max(0.0, lateness_s - period_wall_s)
            self.now_s += max(0.0, wall_s - self._wall_s - stalled_s) * min(1.0, real_time_factor)
        self._wall_s = wall_s
        return self.now_s
