"""Per-cycle cost of the diagnostics core, as the controller pays it at 400 Hz.

A virtual cell (preset R250 Polna, noise on, the step programme of bench_diagnostics) records its
samples; the core then takes them again, timed alone (µs per update), and once under cProfile.

    python benchmarks/bench_diagnostics_cost.py [--seconds 60] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from bench_diagnostics import Cell
from figures import Figure, add_json_option, write_json

from positioner_controller.diagnostics import CellSample, Diagnostics, DiagnosticThresholds
from positioner_lab.virtual import CONTROL_PERIOD_S
from positioner_sim.presets import load_preset

PRESET = 'R250 Polna'


def record(seconds: float) -> tuple[list[CellSample], DiagnosticThresholds, float]:
    """The samples a cell of PRESET feeds its diagnostics over ``seconds`` of steps 20 <-> 80 %."""
    params = load_preset(PRESET)
    cell = Cell(params, seed=0)
    samples: list[CellSample] = []
    original = cell.diagnostics.update
    cell.diagnostics.update = lambda sample: (samples.append(sample), original(sample))[1]
    hold_s = max(2.0, 4.0 * max(cell.t_up_s, cell.t_down_s))
    command = 20.0
    while len(samples) * CONTROL_PERIOD_S < seconds:
        cell.run(command, hold_s)
        command = 100.0 - command
    return samples, cell.diagnostics.thresholds, params.supply_kpa


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument(
        '--profile', action='store_true', help='also print the cProfile of one pass'
    )
    add_json_option(parser)
    args = parser.parse_args()
    samples, thresholds, supply_kpa = record(args.seconds)
    best_s = float('inf')
    for _ in range(3):
        diagnostics = Diagnostics(thresholds, nominal_supply_kpa=supply_kpa)
        started = time.perf_counter()
        for sample in samples:
            diagnostics.update(sample)
        best_s = min(best_s, time.perf_counter() - started)
    print(
        f'{PRESET}: {len(samples)} samples ({len(samples) * CONTROL_PERIOD_S:.0f} s at 400 Hz), '
        f'{1e6 * best_s / len(samples):.2f} µs per update (best of 3), '
        f'{100 * best_s / (len(samples) * CONTROL_PERIOD_S):.2f} % of one core at 400 Hz'
    )
    write_json(args.json, [Figure('diagnostics update() us', 1e6 * best_s / len(samples))])
    if args.profile:
        diagnostics = Diagnostics(thresholds, nominal_supply_kpa=supply_kpa)
        profiler = cProfile.Profile()
        profiler.runcall(lambda: [diagnostics.update(sample) for sample in samples])
        pstats.Stats(profiler).sort_stats('tottime').print_stats(12)


if __name__ == '__main__':
    main()
