"""``positioner presets``: the simulated actuators, with their Table 1 and Table 2 data."""

from __future__ import annotations

import argparse
import dataclasses
import json

from positioner_sim.presets import DEFAULT_PRESET, preset_table


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'presets',
        help='list the Table 1 actuator presets (no ROS)',
        description='The actuators the simulator knows: Table 1 geometry, '
        'supply and action, the chosen bench range, and the '
        'Table 2 time constants they are calibrated to.',
    )
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    table = preset_table()
    if args.json:
        print(
            json.dumps(
                {
                    'default': DEFAULT_PRESET,
                    'presets': [dataclasses.asdict(info) for info in table],
                },
                indent=2,
            )
        )
        return 0
    print(
        f'  {"actuator":22} {"stroke":>6} {"diam.":>5} {"area":>6} {"vol.":>6} {"p_s":>4} '
        f'{"action":7} {"bench":>7} {"T_up":>5} {"T_down":>6}'
    )
    print(
        f'  {"":22} {"mm":>6} {"mm":>5} {"cm2":>6} {"dm3":>6} {"kPa":>4} {"":7} {"kPa":>7} '
        f'{"s":>5} {"s":>6}'
    )
    for info in table:
        marker = '*' if info.name == DEFAULT_PRESET else ' '
        bench = f'{info.bench_kpa[0]:g}-{info.bench_kpa[1]:g}'
        print(
            f'{marker} {info.name:22} {info.stroke_mm:6.1f} {info.diameter_mm:5g} '
            f'{info.area_cm2:6g} {info.volume_dm3:6.3f} {info.supply_kpa:4g} {info.action:7} '
            f'{bench:>7} {info.t_up_s:5.2f} {info.t_down_s:6.2f}'
        )
    print(f'* default ({DEFAULT_PRESET})')
    return 0
