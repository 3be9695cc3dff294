"""Algorithm 1 on the simulated actuator in virtual time: no ROS, no real waiting.

The identification is the autotune node's own core (:class:`positioner_autotune.identification.Identifier`);
only the transport differs: here each drive request goes straight to the plant core, and each
2.5 ms sample straight back.
"""
from __future__ import annotations

from collections.abc import Callable

from positioner_autotune.identification import DriveRequest, IdentificationConfig, IdentificationResult, Identifier
from positioner_autotune.signature import SignatureConfig, SignatureReport, SignatureSweep
from positioner_runtime.drive_services import DRIVE_SERVICES
from positioner_sim.model import ActuatorParams, ActuatorSim, DriveSource, Faults, Reading

CONTROL_PERIOD_S = 0.0025  # the positioner's sample time (paper, section 6)

#: The drive source each request of the identifier puts in force, as the simulator's services do.
SOURCE_OF_REQUEST = {request: DriveSource(DRIVE_SERVICES[request.value]) for request in DriveRequest}


def run_identifier(identifier: Identifier, sim: ActuatorSim, advance: Callable[[], Reading]) -> None:
    """Drive ``sim`` by ``identifier`` from its present state until the identifier is done.

    ``advance`` moves the plant on by one sample period and returns the new reading (the caller may
    run its controller and record in it); each drive request takes effect from the next period, as
    the simulator's services apply it. The outcome is in ``identifier.result`` or ``.error``.
    """
    sim.set_drive_source(SOURCE_OF_REQUEST[identifier.start(sim.time_s)])
    while not identifier.done:
        reading = advance()
        request = identifier.update(sim.time_s, reading.travel_mm, reading.chamber_pressure_kpa,
                                     reading.drive_source == DriveSource.CHARGE)
        if request is not None:
            sim.set_drive_source(SOURCE_OF_REQUEST[request])


def identify(sim: ActuatorSim, config: IdentificationConfig | None = None,
             period_s: float = CONTROL_PERIOD_S, method: str = 'full') -> IdentificationResult:
    """Run Algorithm 1 (``method`` 'full' or 'quick') on ``sim`` from its present state; raise the
    identifier's error on failure."""
    identifier = Identifier(config, method)
    run_identifier(identifier, sim, lambda: sim.advance(period_s))
    if identifier.error is not None:
        raise identifier.error
    return identifier.result


def identify_actuator(params: ActuatorParams, *, seed: int = 0, noise: bool = True, faults: Faults | None = None,
                      config: IdentificationConfig | None = None, method: str = 'full') -> IdentificationResult:
    """A fresh simulator of ``params`` (resting, discharged), then :func:`identify`."""
    sim = ActuatorSim(params, seed=seed, noise=noise)
    if faults is not None:
        sim.set_faults(faults)
    return identify(sim, config, method=method)


def slip_jumps_pct(params: ActuatorParams, *, creep_opening: float = 3e-4, duration_s: float = 100.0) -> list[float]:
    """The stick-slip jumps of the stem while the chamber creeps up through the middle of the range.

    The noise-free actuator is charged to 40 % of its travel, rested, then driven just past the I/P
    dead band (by ``creep_opening`` of the drive range), so that the pressure rises far slower than
    the stem could follow: it sticks, breaks away and slips, again and again. Each jump is the stem's
    true travel over one run of motion between two rests, in % of the travel between the stops, up to
    60 % of the travel or ``duration_s``. A jump wider than the +-0.1 % band of criterion (d) is one
    no tuning can hold.
    """
    sim = ActuatorSim(params, noise=False)
    start_mm = sim.stem_travel_mm
    range_mm = params.stop_charged_mm - params.stop_discharged_mm
    sim.set_drive(0.5)
    while abs(sim.stem_travel_mm - start_mm) < 0.4 * range_mm:
        sim.advance(CONTROL_PERIOD_S)
    sim.set_drive(0.0)
    sim.advance(0.1)
    sim.set_drive(params.ip_dead_band + creep_opening)
    jumps, moved_mm, last_mm = [], 0.0, sim.stem_travel_mm
    while sim.time_s < duration_s and abs(last_mm - start_mm) < 0.6 * range_mm:
        sim.advance(CONTROL_PERIOD_S)
        step_mm, last_mm = abs(sim.stem_travel_mm - last_mm), sim.stem_travel_mm
        if step_mm > 0.0:
            moved_mm += step_mm
        elif moved_mm:
            jumps.append(100.0 * moved_mm / range_mm)
            moved_mm = 0.0
    return jumps


def signature(sim: ActuatorSim, config: SignatureConfig | None = None, area_cm2: float = 0.0,
              period_s: float = CONTROL_PERIOD_S) -> SignatureReport:
    """The valve signature sweep on ``sim`` from its present state, its drive applied as the controller's
    would be (the live node publishes it on ``actuator/drive``); raise the sweep's error on failure."""
    sweep = SignatureSweep(config, area_cm2)
    sim.set_drive_source(DriveSource.CONTROLLER)
    reading = sim.read()
    while not sweep.done:
        sim.set_drive(sweep.update(sim.time_s, reading.travel_mm, reading.chamber_pressure_kpa,
                                   reading.supply_pressure_kpa))
        reading = sim.advance(period_s)
    sim.set_drive(0.0)
    if sweep.error is not None:
        raise sweep.error
    return sweep.report
