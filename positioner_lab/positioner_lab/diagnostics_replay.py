"""The valve diagnostics of a recording: the live controller's detector core replayed over a bag.

Each ``actuator/state`` is one cycle, as in the controller (``trigger: sample``); what the
controller knew at that cycle comes from the latest ``positioner/status`` stamped at or before it:
the mode, the ramped set point and the travel range (for the travel on the CV scale). Two things
differ from the live cell, both small: the set point is the status's (25 Hz by default) held
between statuses, so a ramping set point lags by up to one status period; and the controller's
saturation flag is not recorded, so drive saturation is judged from the applied drive alone. The
nominal supply is the first supply reading, as the controller's ``diagnostics.supply_nominal_kpa:
0`` takes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from positioner_autotune.rules import SETTINGS
from positioner_controller.diagnostics import CellSample, Diagnostics, DiagnosticThresholds, Level
from positioner_controller.pid import ACTIONS, Mode, PidSettings
from positioner_lab.recording import Recording
from positioner_sim.model import DriveSource


@dataclass(frozen=True)
class AlarmEvent:
    """A detector's level changed at ``t_s`` (the state's stamp): raised, escalated or cleared
    (OK)."""

    t_s: float
    detector: str
    level: Level
    message: str


@dataclass(frozen=True)
class DiagnosticsReplay:
    """Every level change over the recording, the levels at its end, and the valve counters."""

    events: tuple[AlarmEvent, ...]
    final_levels: dict[str, Level]
    alarm_bits: int
    total_travel_pct: float
    reversals: int

    def as_dict(self, t0_s: float) -> dict:
        """Plain values for JSON; times also relative to ``t0_s`` (the recording's start)."""
        return {
            'events': [
                {
                    't_s': e.t_s,
                    'at_s': e.t_s - t0_s,
                    'detector': e.detector,
                    'level': e.level.name,
                    'message': e.message,
                }
                for e in self.events
            ],
            'final_levels': {name: level.name for name, level in self.final_levels.items()},
            'alarm_bits': self.alarm_bits,
            'total_travel_strokes': self.total_travel_pct / 100.0,
            'reversals': self.reversals,
        }


def first_supply_kpa(supply_kpa: np.ndarray) -> float | None:
    """The nominal supply when none is given: the first finite, positive reading."""
    good = np.flatnonzero(np.isfinite(supply_kpa) & (supply_kpa > 0))
    return float(supply_kpa[good[0]]) if len(good) else None


def replay_diagnostics(
    rec: Recording,
    thresholds: DiagnosticThresholds | None = None,
    nominal_supply_kpa: float | None = None,
) -> DiagnosticsReplay:
    """Feed :class:`Diagnostics` one :class:`CellSample` per state of ``rec`` from the first status
    on."""
    states, status = rec.states, rec.status
    nominal = (
        nominal_supply_kpa
        if nominal_supply_kpa is not None
        else first_supply_kpa(states.supply_pressure_kpa)
    )
    diagnostics = Diagnostics(thresholds, nominal_supply_kpa=nominal)
    events: list[AlarmEvent] = []
    which = (
        np.searchsorted(status.t_s, states.t_s, side='right') - 1
    )  # the status each state's cycle knew
    ranges: dict[tuple[float, float, int], PidSettings] = {}
    for k in np.flatnonzero(which >= 0):
        i = which[k]
        key = (float(status.x1_mm[i]), float(status.x2_mm[i]), int(status.action[i]))
        settings = ranges.get(key)
        if settings is None:
            settings = ranges[key] = PidSettings(
                **{name: float(getattr(status, name)[i]) for name in SETTINGS},
                x1_mm=key[0],
                x2_mm=key[1],
                action=ACTIONS[key[2]],
            )
        travel_mm = float(states.travel_mm[k])
        auto = (
            int(status.mode[i]) == Mode.AUTO
            and int(states.drive_source[k]) == DriveSource.CONTROLLER
        )
        sample = CellSample(
            float(states.t_s[k]),
            travel_mm,
            100.0 * settings.travel_cv(travel_mm),
            float(status.setpoint_pct[i]),
            float(states.drive[k]) if auto else math.nan,
            False,
            auto,
            float(states.supply_pressure_kpa[k]),
            float(states.chamber_pressure_kpa[k]),
        )
        events.extend(
            AlarmEvent(sample.t_s, s.name, s.level, s.message) for s in diagnostics.update(sample)
        )
    return DiagnosticsReplay(
        tuple(events),
        {s.name: s.level for s in diagnostics.statuses()},
        diagnostics.alarm_bits,
        diagnostics.total_travel_pct,
        diagnostics.reversals,
    )
