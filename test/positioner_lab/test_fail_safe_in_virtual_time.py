"""The fail action in virtual time (positioner_lab.virtual.VirtualIo): the live simulator's rule on
simulated time."""

from __future__ import annotations

from positioner_autotune.identification import Identifier
from positioner_lab.virtual import CONTROL_PERIOD_S, VirtualIo, run_identifier
from positioner_sim.fail_safe import DEFAULT_DRIVE_TIMEOUT_S
from positioner_sim.model import ActuatorSim, DriveSource
from positioner_sim.presets import load_preset

ACTUATOR = 'R250 Polna'


def run_for(io: VirtualIo, seconds: float, drive: float | None = None) -> list:
    readings = []
    for _ in range(round(seconds / CONTROL_PERIOD_S)):
        if drive is not None:
            io.drive(drive)
        readings.append(io.advance())
    return readings


def test_a_controller_that_stops_driving_leaves_the_valve_vented_at_x1_until_it_drives_again():
    params = load_preset(ACTUATOR)
    sim = ActuatorSim(params, noise=False)
    x1_mm, range_mm = sim.stem_travel_mm, params.stop_charged_mm - params.stop_discharged_mm
    io = VirtualIo(sim)
    run_for(io, 1.0, drive=0.6)  # charging
    moved_mm = sim.stem_travel_mm
    assert abs(moved_mm - x1_mm) > 0.3 * range_mm
    held = run_for(
        io, 0.98 * DEFAULT_DRIVE_TIMEOUT_S
    )  # the drive of the last period stays in force meanwhile
    assert {r.drive_source for r in held} == {DriveSource.CONTROLLER} and io.rule.trips == 0
    lost = run_for(io, 8.0)
    assert (
        lost[-1].drive_source == DriveSource.FAIL_SAFE
        and lost[-1].drive == -1.0
        and io.rule.trips == 1
    )
    assert abs(sim.stem_travel_mm - x1_mm) < 0.03 * range_mm
    assert io.rule.drive_lost_s(sim.time_s) > 8.0
    back = run_for(io, CONTROL_PERIOD_S, drive=0.5)
    assert back[-1].drive_source == DriveSource.CONTROLLER and back[-1].drive == 0.5


def test_an_identification_neither_trips_nor_lets_its_forcing_lapse():
    sim = ActuatorSim(
        load_preset('37-9 Masoneilan')
    )  # its discharges are forced for longer than a lease
    io = VirtualIo(sim)
    identifier = Identifier()
    run_identifier(identifier, io, io.advance)
    assert identifier.result is not None and sim.time_s > 2 * io.rule.settings.forcing_lease_s
    assert io.rule.trips == 0 and io.rule.lapses == 0
