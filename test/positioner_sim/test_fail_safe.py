"""The fail-action and lease rule (positioner_sim.fail_safe) on a clock the test sets."""

from __future__ import annotations

import pytest

from positioner_sim.errors import SimError
from positioner_sim.fail_safe import FailSafe, FailSafeSettings, ScheduleClock
from positioner_sim.model import DriveSource

SETTINGS = FailSafeSettings(drive_timeout_s=0.2, forcing_lease_s=1.0)


def test_a_never_driven_simulator_rests_under_the_controller_and_does_not_trip():
    rule = FailSafe(SETTINGS)
    assert rule.source(100.0) == DriveSource.CONTROLLER and rule.trips == 0


def test_a_drive_older_than_the_timeout_trips_once_and_a_fresh_one_gives_control_back():
    rule = FailSafe(SETTINGS)
    rule.drive_received(1.0)
    assert rule.source(1.2) == DriveSource.CONTROLLER  # at the timeout: not yet
    assert rule.source(1.21) == DriveSource.FAIL_SAFE
    assert rule.source(3.0) == DriveSource.FAIL_SAFE and rule.trips == 1
    assert rule.drive_lost_s(3.0) == pytest.approx(2.0, abs=1e-9)
    rule.drive_received(3.0)
    assert rule.source(3.0) == DriveSource.CONTROLLER and rule.drive_lost_s(3.0) == 0.0
    assert rule.source(3.5) == DriveSource.FAIL_SAFE and rule.trips == 2


def test_a_lease_not_renewed_lapses_to_the_controller_and_the_owner_counts_as_lost():
    rule = FailSafe(SETTINGS)
    rule.force(DriveSource.CHARGE, 0.0)
    assert rule.source(0.9) == DriveSource.CHARGE and rule.lease_left_s(0.9) == pytest.approx(0.1)
    assert rule.renew(0.9) == DriveSource.CHARGE  # renewed: good until 1.9
    assert rule.source(1.8) == DriveSource.CHARGE and rule.lapses == 0
    assert rule.source(1.95) == DriveSource.CONTROLLER
    assert rule.lapses == 1 and rule.owner_lost and rule.last_lapse.source == DriveSource.CHARGE
    assert rule.last_lapse.at_s == pytest.approx(1.9)
    with pytest.raises(SimError, match='nothing is forced'):
        rule.renew(2.0)
    # The controller had one drive timeout from the lapse to drive; it did not (it is dead):
    # fail-safe.
    assert rule.source(2.2) == DriveSource.FAIL_SAFE and rule.trips == 1
    rule.force(DriveSource.HOLD, 2.3)  # a new owner
    assert not rule.owner_lost and rule.source(2.3) == DriveSource.HOLD


def test_a_lease_that_ran_out_cannot_be_renewed_before_anyone_judged_it():
    rule = FailSafe(SETTINGS)
    rule.force(DriveSource.DISCHARGE, 0.0)
    with pytest.raises(SimError, match='renew refused'):
        rule.renew(1.5)
    assert rule.lapses == 1


def test_the_drive_timeout_does_not_apply_under_a_forced_source_and_release_gives_a_grace():
    rule = FailSafe(SETTINGS)
    rule.drive_received(0.0)
    rule.force(DriveSource.HOLD, 0.1)
    for t in (0.5, 0.9, 1.0):
        rule.renew(t)
        assert rule.source(t) == DriveSource.HOLD
    rule.release(1.0)
    assert (
        rule.source(1.15) == DriveSource.CONTROLLER
    )  # the drive is 1.15 s old, the release 0.15 s
    assert rule.source(1.25) == DriveSource.FAIL_SAFE
    with pytest.raises(SimError, match='not a forced source'):
        rule.force(DriveSource.FAIL_SAFE, 2.0)


def test_the_worst_drive_age_is_kept_per_window():
    rule = FailSafe(SETTINGS)
    for t in (0.0, 0.01, 0.05, 0.06):
        rule.drive_received(t)
    assert rule.take_max_age_s(0.07) == pytest.approx(0.04)
    assert rule.take_max_age_s(0.08) == pytest.approx(0.02)  # (the present age counts)


@pytest.mark.parametrize(
    'settings',
    [
        FailSafeSettings(drive_timeout_s=0.0),
        FailSafeSettings(forcing_lease_s=float('nan')),
        FailSafeSettings(forcing_lease_s=1e6),
    ],
)
def test_settings_out_of_range_are_refused_by_name(settings):
    with pytest.raises(SimError, match='drive_timeout_s|forcing_lease_s'):
        settings.validate()


def test_the_schedule_clock_leaves_out_the_simulators_own_stall_and_runs_at_sim_speed_below_1():
    period_s = 0.0025
    clock = ScheduleClock()
    assert clock.wake(10.0, 0.0001, period_s, 1.0) == 0.0
    assert clock.wake(10.0025, 0.0001, period_s, 1.0) == pytest.approx(0.0025)
    # A 500 ms stall: the wake is 500 ms after the last, its first state 497.5 ms late; what counts
    # is
    # the period and one period of lateness, the rest is the stall.
    assert clock.wake(10.5025, 0.4975, period_s, 1.0) == pytest.approx(0.0025 + 2 * period_s)
    # Behind by one period on every wake (two states each) is no stall: the drive ages in real
    # time.
    assert clock.wake(10.5075, 0.0025, period_s, 1.0) == pytest.approx(0.0075 + 0.005)
    slow = ScheduleClock()
    slow.wake(0.0, 0.0, 0.025, 0.1)
    assert slow.wake(0.025, 0.0, 0.025, 0.1) == pytest.approx(0.0025)  # a simulated period
