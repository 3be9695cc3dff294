"""``positioner step-test``: the closed-loop acceptance of one actuator in virtual time, criteria
(a)-(e)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from positioner_autotune.rules import BASES, SETTINGS, RulesError, load_rules
from positioner_bringup.errors import CommandError
from positioner_bringup.commands.actuator_options import actuator_from_args, add_actuator_options
from positioner_controller.errors import ControllerError
from positioner_lab.calibration import StepTest, step_test
from positioner_lab.errors import ExpertError
from positioner_lab.expert import SCENARIOS
from positioner_sim.model import SimError

SETTING_OPTIONS = {name: '--' + name.replace('_', '-') for name in SETTINGS}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'step-test',
        help='closed-loop acceptance of an actuator in virtual time: criteria (a)-(e)',
        description='Identify the actuator (Algorithm 1, for the travel range x1..x2), then run '
        'the closed loop '
        'of controller and simulator in virtual time: 10 % steps at both ends of the range and '
        '70 % steps, with the supply at 80, 100 and 120 % of nominal, each with the settings '
        'as given and with each of them at 50 % and 150 %. Prints per scenario the worst '
        'overshoot_pct, ss_error_pct, settle_s (+-0.1 %), aperiodic and pass, then the overall '
        'pass; the exit status is 0 if it passes, 1 if not.',
    )
    add_actuator_options(parser)
    settings = parser.add_argument_group('settings', 'all four, or --autotune')
    settings.add_argument('--kp', type=float, help='proportional gain')
    settings.add_argument('--ti-s', type=float, help='integral time, s')
    settings.add_argument('--td-s', type=float, help='derivative time, s')
    settings.add_argument('--tr-s', type=float, help='ramp time of a 100 %% command step, s')
    settings.add_argument(
        '--autotune',
        action='store_true',
        help='the settings of the rules at the identified T_up, T_down, as the autotune applies '
        'them',
    )
    parser.add_argument(
        '--rules',
        type=Path,
        metavar='RULES.yaml',
        help='rules for --autotune (default: the packaged)',
    )
    parser.add_argument(
        '--basis',
        choices=BASES,
        default='both',
        help="rules basis for --autotune (default 'both')",
    )
    parser.add_argument('--seed', type=int, default=0, help='sensor noise seed (default 0)')
    parser.add_argument(
        '--replicas', type=int, default=2, help='runs of the nominal scenario (default 2)'
    )
    parser.add_argument('--json', action='store_true', help='print the result as JSON')
    parser.set_defaults(run=run)


def _tuned(args: argparse.Namespace) -> dict[str, float] | None:
    given = {name: getattr(args, name) for name in SETTINGS if getattr(args, name) is not None}
    if args.autotune:
        if given:
            dropped = ', '.join(SETTING_OPTIONS[name] for name in given)
            raise CommandError(f'--autotune sets the settings itself; drop {dropped}')
        return None
    if args.rules is not None:
        raise CommandError('--rules needs --autotune')
    missing = [SETTING_OPTIONS[name] for name in SETTINGS if name not in given]
    if missing:
        raise CommandError(f"give {', '.join(missing)} too, or --autotune")
    return given


def _number(value: float) -> float | None:
    return value if math.isfinite(value) else None


def as_json(test: StepTest) -> dict:
    """The step test as plain data; figures that do not exist (a step that never settled) are
    null."""
    acceptance, identified = test.acceptance, test.identified
    scenarios = []
    for result in acceptance.scenarios:
        steps = [
            {
                'from_pct': step.from_pct,
                'to_pct': step.to_pct,
                'counts': counts,
                'overshoot_pct': step.overshoot_pct,
                'ss_error_pct': step.ss_error_pct,
                'settle_s': _number(step.settle_s),
                'settle_wide_s': _number(wide),
                'aperiodic': step.aperiodic,
            }
            for step, wide, counts in zip(result.steps, result.settle_wide_s, result.counts)
        ]
        scenarios.append(
            {
                'scenario': result.scenario.name,
                'supply_factor': result.scenario.supply_factor,
                'setting': result.scenario.setting,
                'factor': result.scenario.factor,
                'overshoot_pct': result.overshoot_pct,
                'ss_error_pct': result.ss_error_pct,
                'settle_s': _number(result.settle_s),
                'aperiodic': result.aperiodic,
                'pass': result.passed,
                'steps': steps,
            }
        )
    return {
        'actuator': test.actuator,
        'autotune': test.rules is not None,
        'identified': {
            'x1_mm': identified.x1_mm,
            'x2_mm': identified.x2_mm,
            't_up_s': identified.t_up_s,
            't_down_s': identified.t_down_s,
            'duration_s': identified.duration_s,
        },
        'settings': {name: getattr(test.settings, name) for name in SETTINGS},
        'scenarios': scenarios,
        'response_time_s': acceptance.response_time_s,
        'margins': {name: _number(value) for name, value in vars(acceptance.margins).items()},
        'pass': acceptance.passed,
    }


def format_test(test: StepTest) -> str:
    """The step test as a table, one scenario a line, then the response time, margins and
    verdict."""
    identified, acceptance = test.identified, test.acceptance
    how = 'autotune with the rules' if test.rules is not None else 'as given'
    lines = [
        f'{test.actuator}: x1 {identified.x1_mm:.3f} mm, x2 {identified.x2_mm:.3f} mm, '
        f'T_up {identified.t_up_s:.3f} s, T_down {identified.t_down_s:.3f} s '
        f'(Algorithm 1, {identified.duration_s:.1f} s)',
        f'settings ({how}): '
        + ', '.join(f'{name} {getattr(test.settings, name):.4g}' for name in SETTINGS),
        f"{'scenario':34}  {'overshoot_pct':>13}  {'ss_error_pct':>12}  {'settle_s':>8}  "
        f"{'aperiodic':>9}  pass",
    ]
    for result in acceptance.scenarios:
        settle = f'{result.settle_s:8.3f}' if math.isfinite(result.settle_s) else f"{'never':>8}"
        lines.append(
            f'{result.scenario.name:34}  {result.overshoot_pct:13.3f}  '
            f'{result.ss_error_pct:+12.3f}  '
            f"{settle}  {'yes' if result.aperiodic else 'no':>9}  "
            f"{'yes' if result.passed else 'NO'}"
        )
    m = acceptance.margins
    lines += [
        f'response time {acceptance.response_time_s:.3f} s (geometric mean of the nominal '
        'settling into +-0.5 %)',
        f'margins: (a) {m.a_hold_fraction:.2f} of a hold, (b) {m.b_hold_fraction:.2f} of a hold, '
        f'(c) {m.c_overshoot_pct:.3f} %, (d) {m.d_ss_error_pct:.3f} %, (e) '
        f'{m.e_hold_fraction:.2f} of a hold, '
        f'{m.e_overshoot_pct:.3f} %, {m.e_ss_error_pct:.3f} %',
        f"pass: {'yes' if acceptance.passed else 'NO'} ({len(SCENARIOS)} scenarios)",
    ]
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    params = actuator_from_args(args)
    tuned = _tuned(args)
    try:
        rules = [load_rules(args.rules)] if args.rules is not None else None
        (test,) = step_test(
            params,
            tuned if tuned is not None else rules,
            basis=args.basis,
            seed=args.seed,
            replicas=args.replicas,
        )
    except (RulesError, ExpertError, SimError, ControllerError) as err:
        raise CommandError(str(err)) from err
    print(json.dumps(as_json(test), indent=2) if args.json else format_test(test))
    return 0 if test.passed else 1
