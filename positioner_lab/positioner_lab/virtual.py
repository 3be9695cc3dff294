"""Algorithm 1 on the simulated actuator in virtual time: no ROS, no real waiting.

The identification is the autotune node's own core (:class:`positioner_autotune.identification.Identifier`);
only the transport differs: here each drive request goes straight to the plant core, and each
2.5 ms sample straight back.
"""
from __future__ import annotations

from positioner_autotune.identification import DriveRequest, IdentificationConfig, IdentificationResult, Identifier
from positioner_sim.model import ActuatorParams, ActuatorSim, DriveSource, Faults

CONTROL_PERIOD_S = 0.0025  # the positioner's sample time (paper, section 6)

SOURCE_OF_REQUEST = {
    DriveRequest.CHARGE: DriveSource.CHARGE,
    DriveRequest.DISCHARGE: DriveSource.DISCHARGE,
    DriveRequest.HOLD: DriveSource.HOLD,
    DriveRequest.RELEASE: DriveSource.CONTROLLER,
}


def identify(sim: ActuatorSim, config: IdentificationConfig | None = None,
             period_s: float = CONTROL_PERIOD_S) -> IdentificationResult:
    """Run Algorithm 1 on ``sim`` from its present state; raise the identifier's error on failure."""
    identifier = Identifier(config)
    sim.set_drive_source(SOURCE_OF_REQUEST[identifier.start(sim.time_s)])
    while not identifier.done:
        reading = sim.advance(period_s)
        request = identifier.update(sim.time_s, reading.travel_mm, reading.chamber_pressure_kpa,
                                     reading.drive_source == DriveSource.CHARGE)
        if request is not None:
            sim.set_drive_source(SOURCE_OF_REQUEST[request])
    if identifier.error is not None:
        raise identifier.error
    return identifier.result


def identify_actuator(params: ActuatorParams, *, seed: int = 0, noise: bool = True, faults: Faults | None = None,
                      config: IdentificationConfig | None = None) -> IdentificationResult:
    """A fresh simulator of ``params`` (resting, discharged), then :func:`identify`."""
    sim = ActuatorSim(params, seed=seed, noise=noise)
    if faults is not None:
        sim.set_faults(faults)
    return identify(sim, config)
