"""The actuator options shared by every subcommand that simulates one (cell, identify,
step-test)."""

from __future__ import annotations

import argparse

from positioner_bringup.errors import CommandError
from positioner_sim.model import ActuatorParams, SimError
from positioner_sim.selection import node_parameters, select_actuator


def add_actuator_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        'actuator', 'a Table 1 preset (default R1-400 Polna), or its geometry'
    )
    group.add_argument(
        '--actuator',
        metavar='NAME',
        help='preset name as in Table 1 (positioner presets lists them)',
    )
    group.add_argument('--stroke-mm', type=float, help='rated stroke, mm')
    group.add_argument('--area-cm2', type=float, help='effective diaphragm area, cm2')
    group.add_argument('--volume-dm3', type=float, help='chamber volume, dm3')
    group.add_argument('--supply-kpa', type=float, help='supply pressure, kPa gauge')
    group.add_argument(
        '--bench-kpa',
        type=float,
        nargs=2,
        metavar=('LO', 'HI'),
        help='spring bench range, kPa gauge',
    )
    group.add_argument(
        '--action',
        choices=('normal', 'reverse'),
        help='normal (air-to-close) or reverse (air-to-open)',
    )


def geometry_from_args(args: argparse.Namespace) -> dict[str, object]:
    """The geometry options the user gave (None for the others)."""
    return {
        'stroke_mm': args.stroke_mm,
        'area_cm2': args.area_cm2,
        'volume_dm3': args.volume_dm3,
        'supply_kpa': args.supply_kpa,
        'bench_kpa': tuple(args.bench_kpa) if args.bench_kpa else None,
        'action': args.action,
    }


def actuator_from_args(args: argparse.Namespace) -> ActuatorParams:
    """The actuator the options describe; a clear error for a wrong name or incomplete geometry."""
    try:
        return select_actuator(args.actuator, **geometry_from_args(args))
    except SimError as err:
        raise CommandError(str(err)) from err


def actuator_node_parameters(args: argparse.Namespace) -> dict[str, object]:
    """The same choice as actuator_sim node parameters (validated here first, so errors come
    early)."""
    try:
        return node_parameters(args.actuator, **geometry_from_args(args))
    except SimError as err:
        raise CommandError(str(err)) from err
