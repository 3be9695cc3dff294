"""``positioner fit-rules``: fit rules R1-R8 to an expert's tuning table, print the fit, write the
YAML."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from positioner_autotune.rules import (
    DEFAULT_MODEL,
    MODELS,
    RULES_KIND,
    FitQuality,
    RulesError,
    dump_rules,
    fit_rules,
    read_expert_csv,
)
from positioner_bringup.commands.outputs import add_force_option, check_outputs, command_error
from positioner_bringup.errors import CommandError
from positioner_lab.calibration import rule_limits
from positioner_runtime.errors import FileError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'fit-rules',
        help='fit the tuning rules R1-R8 to an expert table (CSV) and write a rules YAML',
        description='Least-squares fit of the rules R1-R8 to EXPERT.csv (columns actuator, '
        't_up_s, t_down_s, '
        'kp, ti_s, td_s, tr_s; one actuator a line). Prints the fit quality of each rule; with -o '
        'writes the rules file the autotune node loads (parameter rules_file).',
    )
    parser.add_argument(
        'expert_csv', type=Path, metavar='EXPERT.csv', help='the expert tuning table'
    )
    parser.add_argument(
        '-o',
        '--output',
        type=Path,
        metavar='RULES.yaml',
        help='write the fitted rules here: a new file, or rules positioner wrote there',
    )
    add_force_option(parser)
    parser.add_argument(
        '--model',
        choices=tuple(MODELS),
        default=DEFAULT_MODEL,
        help=f"rule shapes (default {DEFAULT_MODEL!r}, the shipped rules' shapes: power laws, kp "
        "level "
        "above a corner time); 'paper' (section 5.2) or 'power' (every rule a power law)",
    )
    parser.set_defaults(run=run)


def format_quality(quality: FitQuality) -> str:
    """The fit statistics as a table, one rule a line; rms relative error in percent."""
    lines = [
        f"{'rule':4}  {'basis':5}  {'setting':7}  {'law':12}  {'n':>3}  {'r2':>7}  "
        f"{'rms rel err':>11}"
    ]
    for stat in quality.stats:
        r2 = f'{stat.r2:7.4f}' if math.isfinite(stat.r2) else f"{'n/a':>7}"
        rms = (
            f'{100.0 * stat.rms_rel_error:10.2f}%'
            if math.isfinite(stat.rms_rel_error)
            else f"{'n/a':>11}"
        )
        lines.append(
            f'{stat.rule:4}  {stat.basis:5}  {stat.setting:7}  {stat.law:12}  {stat.n:3d}  {r2}  '
            f'{rms}'
        )
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    inputs = [args.expert_csv]
    if args.output is not None:
        check_outputs([args.output], RULES_KIND, force=args.force, inputs=inputs)
    try:
        rows = read_expert_csv(args.expert_csv)
        rules, quality = fit_rules(
            rows, limits=rule_limits(), model=args.model, source=args.expert_csv.name
        )
    except RulesError as err:
        raise CommandError(str(err)) from err
    print(f'{len(rows)} actuators from {args.expert_csv}, model {args.model!r}')
    print(format_quality(quality))
    if args.output is not None:
        try:
            dump_rules(rules, args.output, force=args.force, inputs=inputs)
        except FileError as err:
            raise command_error(err) from None
        print(f'wrote {args.output}')
    return 0
