"""Fault campaign of the diagnostics core in virtual time: detection rate, time to detect, false
alarms.

Cells of several presets run a step programme under the autotuned settings (the rules at the
noise-free identified T_up, T_down), the plant and controller cores at 400 Hz as in the live cell,
and :class:`positioner_controller.diagnostics.Diagnostics` fed every cycle. Each fault of the
simulator (supply loss and drop, stuck stem, frozen sensor, noise burst, leak, a packing whose
break-away friction doubled) is injected at a random time. Then: 10 minutes of fault-free steps
spread over all ten presets, every alarm there a false one.

Stiction shows only when the stem breaks away: until its first slip the travel is that of a healthy
valve at rest. The bench takes that moment from the model's truth, which a real cell has not (the
stem, still for a while as a set point holds, slips further than the stiction band), and prints how
late it came after the injection and how soon the detector named it after that.

    python benchmarks/bench_diagnostics.py [--injections 2] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict

import numpy as np

from figures import Figure, add_json_option, write_json

from positioner_autotune.rules import default_rules
from positioner_controller.diagnostics import CellSample, Diagnostics, DiagnosticThresholds, Level
from positioner_controller.pid import Mode, PidSettings, PositionerController
from positioner_lab.virtual import CONTROL_PERIOD_S, identify_actuator
from positioner_sim.model import ActuatorParams, ActuatorSim, Faults
from positioner_sim.presets import load_preset, preset_names

CAMPAIGN_PRESETS = ('AT63SR5 Air Torque', '3271 Samson', '37-9 Masoneilan', 'R250 Polna')
# fault: (how it is injected, the detector that must name it, the least level)
FAULTS = {
    'supply loss': (Faults(supply_factor=0.0), 'supply_pressure', Level.ERROR),
    'supply drop': (Faults(supply_factor=0.7), 'supply_pressure', Level.WARN),
    'stuck stem': (Faults(stuck=True), ('travel_deviation', 'drive_saturation'), Level.WARN),
    'frozen sensor': (Faults(frozen_sensor=True), 'travel_sensor', Level.ERROR),
    'noise burst': (Faults(noise_factor=20.0), 'travel_sensor', Level.WARN),
    'leak': (Faults(leak_conductance_dm3_s_bar=0.01), 'leak', Level.WARN),
    'stiction': (
        Faults(breakaway_factor=2.0),
        'stiction',
        Level.WARN,
    ),  # slip jumps beyond the band
}


SLIP_REST_CYCLES = 10
"""A stem still this many control cycles is at rest, not at the turn of a motion."""


class SlipWatch:
    """From the model's true stem travel: when a stem at rest, the set point held, slipped further
    than ``band_mm`` (the moment the run passes it)."""

    def __init__(self, band_mm: float) -> None:
        self.band_mm = band_mm
        self.slips_s: list[float] = []
        self._last_mm = math.nan
        self._still_cycles = 0
        self._run_from_mm = math.nan

    def update(self, t_s: float, stem_mm: float, holding: bool) -> None:
        still = stem_mm == self._last_mm
        if still or not holding:
            self._still_cycles = self._still_cycles + 1 if still else 0
            self._run_from_mm = math.nan
        elif math.isnan(self._run_from_mm):  # the stem starts to move
            if self._still_cycles >= SLIP_REST_CYCLES:
                self._run_from_mm = self._last_mm
            self._still_cycles = 0
        if abs(stem_mm - self._run_from_mm) > self.band_mm:
            self.slips_s.append(t_s)
            self._run_from_mm = math.nan
        self._last_mm = stem_mm


class Cell:
    """One virtual cell: plant, controller in AUTO under the autotuned settings, diagnostics, and
    the slips of its stem from the model's truth."""

    def __init__(self, params: ActuatorParams, seed: int) -> None:
        identified = identify_actuator(params, noise=False)
        tuned = default_rules().settings(identified.t_up_s, identified.t_down_s, 'both')
        self.t_up_s, self.t_down_s = identified.t_up_s, identified.t_down_s
        self.sim = ActuatorSim(params, seed=seed)
        self.controller = PositionerController(
            PidSettings(**asdict(tuned), x1_mm=identified.x1_mm, x2_mm=identified.x2_mm), Mode.AUTO
        )
        self.diagnostics = Diagnostics(
            DiagnosticThresholds.for_time_constants(identified.t_up_s, identified.t_down_s),
            nominal_supply_kpa=params.supply_kpa,
        )
        self.reading = self.sim.read()
        self.controller.reset(self.reading.travel_mm)
        thresholds = self.diagnostics.thresholds
        self.slips = SlipWatch(
            thresholds.stiction_swing_pct / 100.0 * abs(identified.x2_mm - identified.x1_mm)
        )

    def run(
        self,
        command_pct: float,
        duration_s: float,
        stop_on: tuple[str, ...] = (),
        level: Level = Level.WARN,
    ) -> list[tuple[float, str, Level]]:
        """Follow ``command_pct`` for ``duration_s``; return the alarms raised (t_s, detector,
        level), stopping early once a detector of ``stop_on`` reaches ``level``."""
        alarms = []
        started_s, settle_s = self.sim.time_s, self.diagnostics.thresholds.hold_settle_s
        for _ in range(round(duration_s / CONTROL_PERIOD_S)):
            out = self.controller.update(CONTROL_PERIOD_S, command_pct, self.reading.travel_mm)
            self.sim.set_drive(out.drive)
            self.reading = self.sim.advance(CONTROL_PERIOD_S)
            self.slips.update(
                self.sim.time_s, self.sim.stem_travel_mm, self.sim.time_s - started_s > settle_s
            )
            changed = self.diagnostics.update(
                CellSample(
                    self.sim.time_s,
                    self.reading.travel_mm,
                    out.travel_pct,
                    out.setpoint_pct,
                    out.drive,
                    out.saturated,
                    True,
                    self.reading.supply_pressure_kpa,
                    self.reading.chamber_pressure_kpa,
                )
            )
            for status in changed:
                if status.level > Level.OK:
                    alarms.append((self.sim.time_s, status.name, status.level))
                    if status.name in stop_on and status.level >= level:
                        return alarms
        return alarms


def hold_time_s(cell: Cell) -> float:
    """How long each step of the programme holds: long enough to settle and to hold a while."""
    return max(2.0, 4.0 * max(cell.t_up_s, cell.t_down_s))


def step_programme(rng: np.random.Generator, hold_s: float):
    """Endless (command %, hold s): steps of 10-40 % between 15 % and 85 %, each one a move (a step
    that would leave the range goes the other way, so that no step repeats the level it starts
    from)."""
    level = 50.0
    while True:
        step = rng.choice([-1, 1]) * rng.uniform(10.0, 40.0)
        if not 15.0 <= level + step <= 85.0:
            step = -step
        level = float(np.clip(level + step, 15.0, 85.0))
        yield level, hold_s


def inject(
    name: str, preset: str, rng: np.random.Generator, seed: int
) -> tuple[bool, float, float, list, float]:
    """One injection: (detected, time to detect s, T_up s, false alarms before the fault, time to
    the stem's first slip beyond the stiction band s, nan if none came before the detection)."""
    faults, detectors, level = FAULTS[name]
    detectors = detectors if isinstance(detectors, tuple) else (detectors,)
    cell = Cell(load_preset(preset), seed)
    hold_s = hold_time_s(cell)
    programme = step_programme(rng, hold_s)
    warm_s = hold_s + rng.uniform(0.0, 2 * hold_s)  # a settled step, then a random moment
    false_alarms, t_s = [], 0.0
    while t_s < warm_s - CONTROL_PERIOD_S:
        command, hold = next(programme)
        false_alarms += cell.run(command, min(hold, warm_s - t_s))
        t_s = cell.sim.time_s
    injected_s = cell.sim.time_s
    cell.sim.set_faults(faults)
    limit_s = max(30.0, 20.0 * cell.t_up_s, 3 * hold_s)
    while cell.sim.time_s - injected_s < limit_s:
        command, hold = next(programme)
        alarms = cell.run(command, hold, detectors, level)
        hit = [t for t, detector, lv in alarms if detector in detectors and lv >= level]
        if hit:
            break
    slips = [t for t in cell.slips.slips_s if injected_s <= t <= (hit[0] if hit else math.inf)]
    slip_s = slips[0] - injected_s if slips else math.nan
    return bool(hit), (hit[0] - injected_s if hit else math.nan), cell.t_up_s, false_alarms, slip_s


def fault_free(preset: str, minutes: float, seed: int) -> list[tuple[float, str, Level]]:
    cell = Cell(load_preset(preset), seed)
    programme = step_programme(np.random.default_rng(seed), hold_time_s(cell))
    alarms = []
    while cell.sim.time_s < 60.0 * minutes:
        command, hold = next(programme)
        alarms += cell.run(command, hold)
    return alarms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--injections', type=int, default=2, help='injections per fault type and preset'
    )
    parser.add_argument('--seed', type=int, default=0)
    add_json_option(parser)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    started = time.perf_counter()
    print(
        f"{'fault':14} {'detected':>9} {'rate':>6} {'t detect s (max)':>17} {'max / T_up':>10} "
        f"{'false':>6}"
    )
    slip_ratios, after_slip_ratios, figures, rates_pct, campaign_false = [], [], [], [], 0
    for name in FAULTS:
        detected, times, ratios, false = 0, [], [], 0
        for preset in CAMPAIGN_PRESETS:
            for k in range(args.injections):
                hit, took_s, t_up_s, false_alarms, slip_s = inject(
                    name, preset, rng, seed=args.seed * 1000 + k
                )
                detected += hit
                false += len(false_alarms)
                if hit:
                    times.append(took_s)
                    ratios.append(took_s / t_up_s)
                if name == 'stiction' and hit:
                    slip_ratios.append(slip_s / t_up_s)
                    after_slip_ratios.append((took_s - slip_s) / t_up_s)
        total = len(CAMPAIGN_PRESETS) * args.injections
        print(
            f'{name:14} {detected:4d}/{total:<4d} {detected / total:6.0%} '
            f'{np.median(times) if times else math.nan:8.2f} '
            f'({max(times) if times else math.nan:6.2f}) '
            f'{max(ratios) if ratios else math.nan:10.1f} {false:6d}'
        )
        rates_pct.append(100.0 * detected / total)
        campaign_false += false
        figures.append(
            Figure(
                f'diagnostics, {name}: slowest detection, T_up',
                max(ratios) if ratios else math.nan,
                '<= 10',
            )
        )
    if slip_ratios:
        print(
            f'stiction, from the model\'s truth: the first slip beyond the band came '
            f'{np.nanmin(slip_ratios):.1f}-{np.nanmax(slip_ratios):.1f} T_up after the injection '
            f'(none before the detection: {int(np.isnan(slip_ratios).sum())}); detected '
            f'{np.nanmin(after_slip_ratios):.1f}-{np.nanmax(after_slip_ratios):.1f} T_up after it'
        )
    minutes = 10.0 / len(preset_names())
    false = {preset: fault_free(preset, minutes, args.seed) for preset in preset_names()}
    print(
        f'fault-free: {10.0:g} min of steps over {len(false)} presets, false alarms: '
        f'{sum(len(a) for a in false.values())}'
    )
    for preset, alarms in false.items():
        for t_s, detector, level in alarms[:3]:
            print(f'  {preset}: {detector} {level.name} at {t_s:.2f} s')
    print(f'wall {time.perf_counter() - started:.0f} s')
    write_json(
        args.json,
        [
            Figure('diagnostics: lowest detection rate of a fault, %', min(rates_pct), '== 100'),
            *figures,
            Figure(
                'diagnostics: false alarms, before the faults and in 10 fault-free minutes',
                campaign_false + sum(len(a) for a in false.values()),
                '== 0',
            ),
        ],
    )


if __name__ == '__main__':
    main()
