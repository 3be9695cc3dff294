"""``positioner identify``: Algorithm 1 on the simulated actuator in virtual time."""

from __future__ import annotations

import argparse
import json

from positioner_autotune.identification import IdentificationError
from positioner_bringup.errors import CommandError
from positioner_bringup.commands.actuator_options import actuator_from_args, add_actuator_options
from positioner_lab.virtual import identify_actuator


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'identify',
        help='identify T_up, T_down, x1, x2 of a simulated actuator (no ROS)',
        description='Run Algorithm 1 (the autotune core) on the simulator core in '
        'virtual time: no ROS, no real waiting.',
    )
    add_actuator_options(parser)
    parser.add_argument('--noise-free', action='store_true', help='sensors without noise')
    parser.add_argument(
        '--seed', type=seed, default=0, help='sensor noise seed, an integer >= 0 (default 0)'
    )
    parser.add_argument(
        '--quick',
        action='store_true',
        help="method 'quick': T_up read back from the first charge, no second stroke",
    )
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.set_defaults(run=run)


def seed(text: str) -> int:
    """argparse type of --seed: numpy seeds are integers >= 0."""
    value = int(text)  # a ValueError reads 'invalid seed value'
    if value < 0:
        raise argparse.ArgumentTypeError(f'must be an integer >= 0, got {value}')
    return value


def run(args: argparse.Namespace) -> int:
    params = actuator_from_args(args)
    try:
        result = identify_actuator(
            params,
            seed=args.seed,
            noise=not args.noise_free,
            method='quick' if args.quick else 'full',
        )
    except IdentificationError as err:
        raise CommandError(f'identification of {params.name!r} failed: {err}') from err
    fields = {
        'actuator': params.name,
        'x1_mm': result.x1_mm,
        'x2_mm': result.x2_mm,
        't_up_s': result.t_up_s,
        't_down_s': result.t_down_s,
        'duration_s': result.duration_s,
        'step_durations_s': list(result.step_durations_s),
    }
    if args.json:
        print(json.dumps(fields))
        return 0
    for key in ('actuator', 'x1_mm', 'x2_mm', 't_up_s', 't_down_s', 'duration_s'):
        value = fields[key]
        print(f'{key:12} {value:.4f}' if isinstance(value, float) else f'{key:12} {value}')
    for step, duration in enumerate(result.step_durations_s, start=1):
        print(f'  step {step}    {duration:.3f} s')
    return 0
