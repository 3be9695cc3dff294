"""Autotune (Algorithm 1) duration per Table 1 preset against the paper's Fig. 21 line.

Simulated seconds of the experiment in virtual time (what a real valve would take), the Fig. 21 value
for the chamber volume, their ratio (goal <= 1), and the wall time the virtual run took.

    python benchmarks/bench_autotune_duration.py [--seed 0]
"""
from __future__ import annotations

import argparse
import time

from positioner_lab.reference import fig21_tuning_time_s
from positioner_lab.virtual import identify_actuator
from positioner_sim.presets import load_preset, preset_table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seed', type=int, default=0, help='sensor noise seed')
    args = parser.parse_args()
    print(f"{'actuator':22} {'V dm3':>6} {'duration s':>10} {'Fig.21 s':>9} {'ratio':>6} {'wall s':>7}")
    for info in preset_table():
        started = time.perf_counter()
        result = identify_actuator(load_preset(info.name), seed=args.seed)
        wall_s = time.perf_counter() - started
        line_s = fig21_tuning_time_s(info.volume_dm3)
        print(f'{info.name:22} {info.volume_dm3:6.3f} {result.duration_s:10.2f} {line_s:9.2f} '
              f'{result.duration_s / line_s:6.2f} {wall_s:7.2f}')


if __name__ == '__main__':
    main()
