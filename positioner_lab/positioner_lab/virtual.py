"""Algorithm 1 on the simulated actuator in virtual time: no ROS, no real waiting.

The identification is the autotune node's own core
(:class:`positioner_autotune.identification.Identifier`); only the transport differs: here each
drive request goes straight to the plant core, and each 2.5 ms sample straight back. Who drives the
plant is decided as in the live simulator, by :class:`VirtualIo` on the one rule of
:mod:`positioner_sim.fail_safe`, so that the lab and the live cell agree on the fail action too.
"""

from __future__ import annotations

from collections.abc import Callable

from positioner_autotune.identification import (
    DriveRequest,
    IdentificationConfig,
    IdentificationResult,
    Identifier,
)
from positioner_autotune.signature import SignatureConfig, SignatureReport, SignatureSweep
from positioner_runtime.drive_services import DRIVE_SERVICES
from positioner_sim.fail_safe import FailSafe, FailSafeSettings
from positioner_sim.model import ActuatorParams, ActuatorSim, DriveSource, Faults, Reading

CONTROL_PERIOD_S = 0.0025  # the positioner's sample time (paper, section 6)

#: The drive source each request of the identifier puts in force, as the simulator's services do.
SOURCE_OF_REQUEST = {
    request: DriveSource(DRIVE_SERVICES[request.value]) for request in DriveRequest
}


class VirtualIo:
    """The live simulator's drive handling in virtual time: the controller's drive, the drive
    requests and the fail action, judged by :class:`~positioner_sim.fail_safe.FailSafe` on
    simulated time.

    The owner of a forced source runs in the same loop (the identifier), so it cannot die: its
    lease is renewed every period. A controller that stops driving (``drive`` not called) for the
    drive timeout de-energises the I/P, as in the live cell. A loop that drives every period (the
    closed loop of :mod:`positioner_lab.closed_loop`) can never trip and has no need of it.
    """

    def __init__(self, sim: ActuatorSim, settings: FailSafeSettings = FailSafeSettings()) -> None:
        self.sim = sim
        self.rule = FailSafe(settings)

    def drive(self, drive: float) -> None:
        """The controller's drive of this period."""
        self.sim.set_drive(drive)
        self.rule.drive_received(self.sim.time_s)

    def request(self, request: DriveRequest) -> None:
        """A drive request of the identifier, in force from the next period (a new lease, or the
        release)."""
        source = SOURCE_OF_REQUEST[request]
        if source == DriveSource.CONTROLLER:
            self.rule.release(self.sim.time_s)
        else:
            self.rule.force(source, self.sim.time_s)
        self.sim.set_drive_source(self.rule.source(self.sim.time_s))

    def advance(self, period_s: float = CONTROL_PERIOD_S) -> Reading:
        """One period under the drive source in force now."""
        now_s = self.sim.time_s
        if self.rule.forced is not None:
            self.rule.renew(now_s)
        self.sim.set_drive_source(self.rule.source(now_s))
        return self.sim.advance(period_s)


def run_identifier(identifier: Identifier, io: VirtualIo, advance: Callable[[], Reading]) -> None:
    """Drive ``io``'s plant by ``identifier`` from its present state until the identifier is done.

    ``advance`` moves the plant on by one sample period (through ``io.advance``) and returns the
    new reading (the caller may run its controller and record in it); each drive request takes
    effect from the next period, as the simulator's services apply it. The outcome is in
    ``identifier.result`` or ``.error``.
    """
    io.request(identifier.start(io.sim.time_s))
    while not identifier.done:
        reading = advance()
        request = identifier.update(
            io.sim.time_s,
            reading.travel_mm,
            reading.chamber_pressure_kpa,
            reading.drive_source == DriveSource.CHARGE,
        )
        if request is not None:
            io.request(request)


def identify(
    sim: ActuatorSim,
    config: IdentificationConfig | None = None,
    period_s: float = CONTROL_PERIOD_S,
    method: str = 'full',
) -> IdentificationResult:
    """Run Algorithm 1 (``method`` 'full' or 'quick') on ``sim`` from its present state; raise the
    identifier's error on failure."""
    identifier = Identifier(config, method)
    io = VirtualIo(sim)
    run_identifier(identifier, io, lambda: io.advance(period_s))
    if identifier.error is not None:
        raise identifier.error
    return identifier.result


def identify_actuator(
    params: ActuatorParams,
    *,
    seed: int = 0,
    noise: bool = True,
    faults: Faults | None = None,
    config: IdentificationConfig | None = None,
    method: str = 'full',
) -> IdentificationResult:
    """A fresh simulator of ``params`` (resting, discharged), then :func:`identify`."""
    sim = ActuatorSim(params, seed=seed, noise=noise)
    if faults is not None:
        sim.set_faults(faults)
    return identify(sim, config, method=method)


def slip_jumps_pct(
    params: ActuatorParams, *, creep_opening: float = 3e-4, duration_s: float = 100.0
) -> list[float]:
    """The stick-slip jumps of the stem while the chamber creeps up through the middle of the
    range.

    The noise-free actuator is charged to 40 % of its travel, rested, then driven just past the I/P
    dead band (by ``creep_opening`` of the drive range), so that the pressure rises far slower than
    the stem could follow: it sticks, breaks away and slips, again and again. Each jump is the
    stem's true travel over one run of motion between two rests, in % of the travel between the
    stops, up to 60 % of the travel or ``duration_s``. A jump wider than the +-0.1 % band of
    criterion (d) is one no tuning can hold.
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


def signature(
    sim: ActuatorSim,
    config: SignatureConfig | None = None,
    area_cm2: float = 0.0,
    period_s: float = CONTROL_PERIOD_S,
) -> SignatureReport:
    """The valve signature sweep on ``sim`` from its present state, its drive applied as the
    controller's would be (the live node publishes it on ``actuator/drive``); raise the sweep's
    error on failure."""
    sweep = SignatureSweep(config, area_cm2)
    sim.set_drive_source(DriveSource.CONTROLLER)
    reading = sim.read()
    while not sweep.done:
        sim.set_drive(
            sweep.update(
                sim.time_s,
                reading.travel_mm,
                reading.chamber_pressure_kpa,
                reading.supply_pressure_kpa,
            )
        )
        reading = sim.advance(period_s)
    sim.set_drive(0.0)
    if sweep.error is not None:
        raise sweep.error
    return sweep.report
