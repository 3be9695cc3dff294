"""Controller core + plant core closed at the 2.5 ms control period in virtual time, N loops at
once.

Every loop is an actuator (:class:`~positioner_sim.model.ActuatorParams`, possibly a variant with
another supply) under its own :class:`~positioner_controller.pid.PidSettings`; all follow one
command programme. Each control period the :class:`~positioner_controller.pid.PidBatch` reads the N
travels and sets the N drives, and the :class:`~positioner_sim.model.ActuatorBatch` integrates
them: numpy arrays across the loops, no Python loop over them. The travel is recorded as block
means of ``record_every`` periods (on the controller's CV scale, in percent as the criteria are),
and each step of the programme is measured by :func:`positioner_lab.metrics.step_metrics_array` as
soon as its hold ends, so memory grows with one hold, not with the whole programme.

Physics sub-steps: the plant core checks that a sub-step is stable; :func:`search_substep_s` picks
the coarsest one at half that limit, which leaves the step figures of the presets as at the default
0.25 ms (within the scatter of the sensor noise) for a fraction of the cost.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from positioner_controller.pid import PidBatch, PidSettings
from positioner_lab.errors import ClosedLoopError
from positioner_lab.metrics import OVERSHOOT_LIMIT_PCT, StepMetricsArray, step_metrics_array
from positioner_lab.virtual import CONTROL_PERIOD_S
from positioner_sim.model import DEFAULT_SUBSTEP_S, ActuatorBatch, ActuatorParams, Faults, SimError

WIDE_BAND_PCT = OVERSHOOT_LIMIT_PCT
"""Second settling band: a loop that settles into it has no oscillation beyond the overshoot
limit."""


@dataclass(frozen=True)
class Programme:
    """The CV command (fractions) every loop follows: ``levels[0]`` is approached from rest and
    held ``hold_s[0]`` unmeasured; then each next level is a step, held ``hold_s[i]`` and
    measured."""

    levels: tuple[float, ...]
    hold_s: tuple[float, ...]

    def validate(self) -> Programme:
        """Return self, or raise ClosedLoopError naming what is wrong."""
        problems = []
        if len(self.levels) < 2 or len(self.levels) != len(self.hold_s):
            problems.append(
                f'{len(self.levels)} levels and {len(self.hold_s)} holds: need as many, at least 2'
            )
        problems += [f'level {v!r} outside [0, 1]' for v in self.levels if not 0.0 <= v <= 1.0]
        problems += [
            f'hold {h!r} s must exceed 3 control periods'
            for h in self.hold_s
            if not (math.isfinite(h) and h > 3 * CONTROL_PERIOD_S)
        ]
        problems += [
            f'levels {a!r} -> {b!r} are no step'
            for a, b in zip(self.levels, self.levels[1:])
            if a == b
        ]
        if problems:
            raise ClosedLoopError('programme: ' + '; '.join(problems))
        return self

    @property
    def steps(self) -> tuple[tuple[float, float], ...]:
        """(from, to) of each measured step."""
        return tuple(zip(self.levels[:-1], self.levels[1:]))

    @property
    def duration_s(self) -> float:
        return float(sum(self.hold_s))


@dataclass(frozen=True)
class Loop:
    """One closed loop: the actuator, the faults it runs with and the settings of its
    controller."""

    params: ActuatorParams
    settings: PidSettings
    faults: Faults = Faults()


@dataclass(frozen=True)
class ClosedLoopResult:
    """The figures of every step (arrays over the loops, in the order given), and optionally the
    trace.

    ``settle_wide_s`` (loops x steps) is the settling time into +-WIDE_BAND_PCT. ``t_s``,
    ``travel_pct`` and ``setpoint_pct`` (loops x samples) are empty unless traces were asked for.
    """

    programme: Programme
    steps: tuple[StepMetricsArray, ...]
    settle_wide_s: np.ndarray
    t_s: np.ndarray
    travel_pct: np.ndarray
    setpoint_pct: np.ndarray

    def settle_s(self) -> np.ndarray:
        """Settling times, loops x steps (nan where a step never settled)."""
        return np.stack([step.settle_s for step in self.steps], axis=1)


def run_closed_loop(
    loops: Sequence[Loop],
    programme: Programme,
    *,
    seed: int = 0,
    noise: bool = True,
    substep_s: float = DEFAULT_SUBSTEP_S,
    record_every: int = 1,
    traces: bool = False,
) -> ClosedLoopResult:
    """Run every loop from rest (chamber vented, stem at its discharged stop) through
    ``programme``."""
    programme.validate()
    if not loops:
        raise ClosedLoopError('run_closed_loop needs at least one loop')
    if not (isinstance(record_every, int) and record_every >= 1):
        raise ClosedLoopError(f'record_every={record_every!r} must be an integer >= 1')
    plant = ActuatorBatch(
        [loop.params for loop in loops], seed=seed, noise=noise, substep_s=substep_s
    )
    plant.set_faults([loop.faults for loop in loops])
    reading = plant.read()
    controller = PidBatch([loop.settings for loop in loops], reading.travel_mm)
    block_s = record_every * CONTROL_PERIOD_S
    # Block j averages the readings after periods j*r+1 .. (j+1)*r: its time is their centre.
    offset_s = (record_every + 1) / 2 * CONTROL_PERIOD_S
    steps, settle_wide, t_parts, travel_parts, setpoint_parts = [], [], [], [], []
    start_s = 0.0
    for index, (level, hold_s) in enumerate(zip(programme.levels, programme.hold_s)):
        blocks = max(3, round(hold_s / block_s))
        travel = np.empty((len(loops), blocks))
        setpoint = np.empty((len(loops), blocks)) if traces else None
        for block in range(blocks):
            total = np.zeros(len(loops))
            for _ in range(record_every):
                drive = controller.update(CONTROL_PERIOD_S, level, reading.travel_mm)
                reading = plant.advance(CONTROL_PERIOD_S, drive)
                total += controller.travel_cv(reading.travel_mm)
            travel[:, block] = total * (100.0 / record_every)
            if setpoint is not None:
                setpoint[:, block] = 100.0 * controller.setpoint
        t_s = offset_s + block_s * np.arange(blocks)
        if index:
            step = {
                't0_s': 0.0,
                'from_pct': 100.0 * programme.levels[index - 1],
                'to_pct': 100.0 * level,
            }
            steps.append(step_metrics_array(t_s, travel, **step))
            settle_wide.append(
                step_metrics_array(t_s, travel, band_pct=WIDE_BAND_PCT, **step).settle_s
            )
        if traces:
            t_parts.append(start_s + t_s)
            travel_parts.append(travel)
            setpoint_parts.append(setpoint)
        start_s += blocks * block_s
    empty = np.empty((len(loops), 0))
    return ClosedLoopResult(
        programme,
        tuple(steps),
        np.stack(settle_wide, axis=1),
        np.concatenate(t_parts) if traces else np.empty(0),
        np.concatenate(travel_parts, axis=1) if traces else empty,
        np.concatenate(setpoint_parts, axis=1) if traces else empty,
    )


def search_substep_s(params: ActuatorParams) -> float:
    """The coarsest physics sub-step 2.5 ms / k (k = 2..10) at half the plant's stability limit."""
    for divisions in range(2, 11):
        substep_s = CONTROL_PERIOD_S / divisions
        try:
            ActuatorBatch([params], noise=False, substep_s=2.0 * substep_s)
        except SimError:
            continue
        return substep_s
    return DEFAULT_SUBSTEP_S
