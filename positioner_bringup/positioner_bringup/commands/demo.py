"""``positioner demo``: the main job of ``make demo``."""

from __future__ import annotations

import argparse
from pathlib import Path

from positioner_bringup.errors import CommandError
from positioner_bringup.commands.cell import check_real_time_factor
from positioner_bringup.commands.record import add_storage_option
from positioner_runtime.errors import FileError
from positioner_sim.model import SimError
from positioner_sim.presets import DEFAULT_PRESET, load_preset


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'demo',
        help='cell + recording, autotune, steps, analysis, summary and plots',
        description='Commission the simulated default actuator as a user would and '
        'analyse the recorded bag.',
    )
    parser.add_argument(
        '--actuator', default=DEFAULT_PRESET, help=f'Table 1 preset (default {DEFAULT_PRESET})'
    )
    parser.add_argument(
        '-o',
        '--output',
        type=Path,
        default=Path('demo_output'),
        help='folder for the bag, summary.json and plots (default demo_output): created, or '
        'emptied '
        'of the previous demo output; a folder holding anything else is refused',
    )
    add_storage_option(parser)
    parser.add_argument(
        '--real-time-factor', type=float, default=1.0, help='simulated seconds per wall second'
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from positioner_bringup.demo import format_summary, run_demo

    check_real_time_factor(args.real_time_factor)
    try:
        load_preset(args.actuator)  # a wrong name fails here, not after the cell has started
    except SimError as err:
        raise CommandError(str(err)) from err
    try:
        summary = run_demo(
            args.output,
            actuator=args.actuator,
            real_time_factor=args.real_time_factor,
            storage=args.storage,
        )
    except (RuntimeError, FileError) as err:
        raise CommandError(str(err)) from err
    print()
    print(format_summary(summary))
    print(
        f"\nwritten: {args.output / 'bag'}, {args.output / 'summary.json'}, "
        + ', '.join(summary['figures'])
    )
    return 0
