"""Autotune (Algorithm 1) duration per actuator, full and quick, against the paper's Fig. 21 line.

For every Table 1 preset and the geometry actuators of the tests, over noise seeds: simulated
seconds of the experiment in virtual time (what a real valve would take) for method 'full' and
'quick', their ratio, the Fig. 21 value for the chamber volume, and how far quick's T_up and T_down
lie from full's on the same seed (goal: within 3 %; quick <= 0.6 x full wherever T_down >= 1 s).
'bound' is full's step 3 (the charge to x2) plus its whole T_down, as a fraction of full: the least
a quick method timing all of 95 % -> 35 % would take, which quick's read-off at 65 % undercuts.

    python benchmarks/bench_autotune_duration.py [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import time

from figures import Figure, add_json_option, write_json

from positioner_lab.reference import GEOMETRY_ACTUATORS, fig21_tuning_time_s
from positioner_lab.virtual import identify_actuator
from positioner_sim.model import params_from_geometry
from positioner_sim.presets import load_preset, preset_names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--seeds', type=int, nargs='+', default=[0, 1, 2], help='sensor noise seeds'
    )
    add_json_option(parser)
    args = parser.parse_args()
    actuators = [load_preset(name) for name in preset_names()]
    actuators += [
        params_from_geometry(name=name, **geometry)
        for name, geometry in GEOMETRY_ACTUATORS.items()
    ]
    print(
        f"{'actuator':36} {'seed':>4} {'V dm3':>6} {'full s':>7} {'quick s':>7} {'ratio':>6} "
        f"{'bound':>6} "
        f"{'Fig.21 s':>8} {'T_up s':>7} {'dT_up %':>7} {'T_down s':>8} {'dT_dn %':>7} "
        f"{'wall s':>6}"
    )
    worst_error, misses, slow_ratio = 0.0, [], 0.0
    for params in actuators:
        for seed in args.seeds:
            started = time.perf_counter()
            full = identify_actuator(params, seed=seed)
            quick = identify_actuator(params, seed=seed, method='quick')
            wall_s = time.perf_counter() - started
            up_pct = 100.0 * (quick.t_up_s / full.t_up_s - 1.0)
            down_pct = 100.0 * (quick.t_down_s / full.t_down_s - 1.0)
            ratio = quick.duration_s / full.duration_s
            bound = (full.step_durations_s[2] + full.step_durations_s[4]) / full.duration_s
            worst_error = max(worst_error, abs(up_pct), abs(down_pct))
            if full.t_down_s >= 1.0:
                slow_ratio = max(slow_ratio, ratio)
            if quick.method != 'quick' or ratio >= 1.0 or (full.t_down_s >= 1.0 and ratio > 0.6):
                misses.append(
                    f'{params.name} seed {seed}: ratio {ratio:.3f}, method {quick.method}'
                )
            print(
                f'{params.name:36} {seed:4d} {params.volume_dm3:6.3f} {full.duration_s:7.2f} '
                f'{quick.duration_s:7.2f} '
                f'{ratio:6.3f} {bound:6.3f} {fig21_tuning_time_s(params.volume_dm3):8.2f} '
                f'{full.t_up_s:7.4f} '
                f'{up_pct:+7.2f} {full.t_down_s:8.4f} {down_pct:+7.2f} {wall_s:6.2f}'
            )
    print(f'largest |quick - full| of T_up, T_down: {worst_error:.2f} % (goal 3 %)')
    print(
        'duration goal (quick < full everywhere, <= 0.6 x full where T_down >= 1 s) missed by:'
        + ''.join(f'\n  {miss}' for miss in misses)
        if misses
        else 'duration goal met everywhere'
    )
    write_json(
        args.json,
        [
            Figure('autotune quick vs full, largest |dT_up|, |dT_down| %', worst_error, '<= 3'),
            Figure(
                'autotune quick / full duration, largest where T_down >= 1 s', slow_ratio, '<= 0.6'
            ),
            Figure('autotune runs missing the duration goal', len(misses), '== 0'),
        ],
    )


if __name__ == '__main__':
    main()
