"""A whole cell in virtual time, recorded as a live one's bag would be: autotune, then command
steps.

The same cores as the live nodes (plant, controller, identification, rules), so that tests and
examples can make realistic recordings in milliseconds instead of minutes of ROS.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import NamedTuple

from positioner_autotune.identification import (
    IdentificationError,
    IdentificationResult,
    Identifier,
)
from positioner_autotune.rules import TunedSettings, default_rules
from positioner_controller.pid import ACTIONS, Mode, PidSettings, PositionerController
from positioner_lab.calibration import controller_settings
from positioner_lab.recording import Recording, StateSeries, StatusSeries, ValueSeries, series_of
from positioner_lab.virtual import CONTROL_PERIOD_S, VirtualIo, run_identifier
from positioner_sim.model import ActuatorParams, ActuatorSim, Faults, Reading


class Session(NamedTuple):
    """A virtual-time run of the cell, and what its autotune identified live."""

    recording: Recording
    result: IdentificationResult | None
    error: IdentificationError | None


def simulate_session(
    params: ActuatorParams,
    commands: Sequence[tuple[float, float]] = (),
    *,
    seed: int = 0,
    noise: bool = True,
    faults: Faults | None = None,
    settings: TunedSettings | None = None,
    lead_s: float = 0.05,
    period_s: float = CONTROL_PERIOD_S,
    method: str = 'full',
) -> Session:
    """The cell in virtual time, recorded as the bag of a live one would be: autotune, then steps.

    The controller core and the plant core run every ``period_s`` (the controller's drive applied
    and recorded every period in every mode, MANUAL's the hold drive); after ``lead_s`` in MANUAL
    the autotune's Identifier (``method`` 'full' or 'quick') runs on the states the autotune node
    would see, its requests taking effect from the next period. On success x1, x2 and ``settings``
    (default: the default rules' settings for the identified T_up and T_down, basis 'both', as the
    autotune node applies them) go to the controller, which switches to AUTO and follows
    ``commands``, (command_pct, hold_s) pairs; on failure the session ends ``lead_s`` after the
    release.
    """
    sim = ActuatorSim(params, seed=seed, noise=noise)
    if faults is not None:
        sim.set_faults(faults)
    io = VirtualIo(sim)  # the drive sources and the fail action, as the live simulator has them
    controller = PositionerController(
        PidSettings(kp=1.0, ti_s=10.0, td_s=0.0, tr_s=0.0, x1_mm=0.0, x2_mm=params.stroke_mm),
        Mode.MANUAL,
    )
    reading = sim.read()
    states = [
        (
            0.0,
            reading.travel_mm,
            reading.chamber_pressure_kpa,
            reading.supply_pressure_kpa,
            reading.drive,
            int(reading.drive_source),
        )
    ]
    status: list[tuple] = []
    drives: list[tuple] = []
    issued: list[tuple] = []

    def cycle(command_pct: float | None) -> Reading:
        nonlocal reading
        t_s, s = sim.time_s, controller.settings
        out = controller.update(period_s, command_pct, reading.travel_mm)
        status.append(
            (
                t_s,
                int(controller.mode),
                math.nan if command_pct is None else command_pct,
                out.setpoint_pct,
                out.travel_pct,
                out.error_pct,
                out.drive,
                s.kp,
                s.ti_s,
                s.td_s,
                s.tr_s,
                s.x1_mm,
                s.x2_mm,
                ACTIONS.index(s.action),
                False,
            )
        )
        io.drive(out.drive)  # every mode's, as the live controller publishes it every cycle
        drives.append((t_s, out.drive))
        reading = io.advance(period_s)
        states.append(
            (
                sim.time_s,
                reading.travel_mm,
                reading.chamber_pressure_kpa,
                reading.supply_pressure_kpa,
                reading.drive,
                int(reading.drive_source),
            )
        )
        return reading

    lead = round(lead_s / period_s)
    for _ in range(lead):
        cycle(None)
    identifier = Identifier(method=method)
    run_identifier(identifier, io, lambda: cycle(None))
    result = identifier.result
    if result is None:
        for _ in range(lead):
            cycle(None)
    else:
        tuned = settings or default_rules().settings(result.t_up_s, result.t_down_s, 'both')
        controller.set_settings(controller_settings(asdict(tuned), result))
        controller.set_mode(Mode.AUTO, travel_mm=reading.travel_mm)
        for command_pct, hold_s in commands:
            issued.append((sim.time_s, command_pct))
            for _ in range(round(hold_s / period_s)):
                cycle(command_pct)
    recording = Recording(
        None,
        '',
        series_of(StateSeries, states),
        series_of(StatusSeries, status),
        series_of(ValueSeries, issued),
        series_of(ValueSeries, drives),
    )
    return Session(recording, result, identifier.error)
