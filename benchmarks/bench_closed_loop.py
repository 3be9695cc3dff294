#!/usr/bin/env python3
"""Throughput of the batch closed loop (controller core + plant core in virtual time, N candidates
at once).

Figure: loop-periods per wall second, i.e. candidates x 2.5 ms control periods simulated per
second. Baseline, measured in the same run: the plain per-candidate Python loop the batch replaces,
one ActuatorSim and one PositionerController stepped together, candidate after candidate, at the
same sub-step. Also the shipped rules' step test of a slow preset (R1000 Polna: 28 loops of the
acceptance programme, what the slowest tests of the suite run), with the batch's sub-steps compiled
by numba against numpy's generic equations (the same bits), measured in turn in the same run.
Run: ``source ./env.sh && python benchmarks/bench_closed_loop.py [--quick]``
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

from figures import Figure, add_json_option, write_json

from positioner_controller.pid import PidSettings, PositionerController
from positioner_lab.calibration import step_test
from positioner_lab.closed_loop import Loop, Programme, run_closed_loop, search_substep_s
from positioner_lab.virtual import CONTROL_PERIOD_S, identify_actuator
from positioner_sim import model
from positioner_sim.model import DEFAULT_SUBSTEP_S, ActuatorSim
from positioner_sim.presets import DEFAULT_PRESET, load_preset


def candidates(n: int, x1_mm: float, x2_mm: float) -> list[PidSettings]:
    """n settings spread over the expert's grid range (kp 8..60, Tr 0..8 s)."""
    return [
        PidSettings(
            kp=8.0 + 52.0 * (k % 16) / 15,
            ti_s=50.0 + 10.0 * (k // 16),
            td_s=0.01 * (k % 3),
            tr_s=0.5 * (k % 17),
            x1_mm=x1_mm,
            x2_mm=x2_mm,
        )
        for k in range(n)
    ]


def per_candidate_loop(
    params, settings: list[PidSettings], programme: Programme, substep_s: float
) -> float:
    """Loop-periods per second of the plain Python loop over candidates."""
    periods = 0
    started = time.perf_counter()
    for s in settings:
        sim = ActuatorSim(params, seed=1, substep_s=substep_s)
        controller = PositionerController(s)
        controller.reset(sim.read().travel_mm)
        travel_mm = sim.read().travel_mm
        for level, hold_s in zip(programme.levels, programme.hold_s):
            for _ in range(round(hold_s / CONTROL_PERIOD_S)):
                sim.set_drive(controller.update(CONTROL_PERIOD_S, 100.0 * level, travel_mm).drive)
                travel_mm = sim.advance(CONTROL_PERIOD_S).travel_mm
                periods += 1
    return periods / (time.perf_counter() - started)


def batch_loop(
    params, settings: list[PidSettings], programme: Programme, substep_s: float
) -> float:
    """Loop-periods per second of run_closed_loop over all candidates at once."""
    started = time.perf_counter()
    run_closed_loop([Loop(params, s) for s in settings], programme, seed=1, substep_s=substep_s)
    periods = len(settings) * sum(round(h / CONTROL_PERIOD_S) for h in programme.hold_s)
    return periods / (time.perf_counter() - started)


def step_test_s(preset: str, compiled: bool) -> float:
    """Wall seconds of the shipped rules' step test of ``preset`` (seed 4, as the suite's), on
    the compiled batch or on numpy's generic equations."""
    started = time.perf_counter()
    if compiled:
        step_test(load_preset(preset), seed=4)
    else:
        with mock.patch.object(model, '_batch_kernel', lambda: None):
            step_test(load_preset(preset), seed=4)
    return time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true', help='shorter runs')
    add_json_option(parser)
    args = parser.parse_args()
    params = load_preset(DEFAULT_PRESET)
    model.ActuatorBatch([params]).advance(CONTROL_PERIOD_S, 0.0)  # numba loaded, not timed
    identified = identify_actuator(params, noise=False)
    programme = Programme((0.2, 0.3, 0.9), (1.0, 1.0, 2.0) if args.quick else (2.0, 3.0, 5.0))
    print(
        f'{DEFAULT_PRESET}, programme {programme.duration_s:g} s of virtual time, control period '
        '2.5 ms'
    )
    figures = []
    for substep_s in (DEFAULT_SUBSTEP_S, search_substep_s(params)):
        baseline = per_candidate_loop(
            params, candidates(2, identified.x1_mm, identified.x2_mm), programme, substep_s
        )
        print(
            f'\nsub-step {1e3 * substep_s:.3g} ms; per-candidate Python loop: {baseline:10.0f} '
            'loop-periods/s'
        )
        for n in (16, 128) if args.quick else (16, 128, 512, 2048):
            batch = batch_loop(
                params, candidates(n, identified.x1_mm, identified.x2_mm), programme, substep_s
            )
            print(
                f'  batch of {n:5d}: {batch:12.0f} loop-periods/s -> {batch / baseline:6.1f}x '
                'the per-candidate loop'
            )
        figures.append(
            Figure(
                f'closed loop, batch of {n}, sub-step {1e3 * substep_s:.3g} ms, loop-periods/s',
                batch,
                baseline=baseline,
            )
        )
    preset = 'R1000 Polna'
    times: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(1 if args.quick else 2):
        for compiled in (False, True):
            times[compiled].append(step_test_s(preset, compiled))
    print(
        f'\nstep test of the shipped rules on {preset}: numpy batch '
        f'{", ".join(f"{t:.1f}" for t in times[False])} s, compiled '
        f'{", ".join(f"{t:.1f}" for t in times[True])} s -> '
        f'{min(times[True]) / min(times[False]):.2f} of the time'
    )
    figures.append(
        Figure(
            f'step test of the shipped rules on {preset}, compiled batch, s',
            min(times[True]),
            baseline=min(times[False]),
        )
    )
    write_json(args.json, figures)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
