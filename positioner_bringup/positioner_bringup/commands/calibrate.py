"""``positioner calibrate``: the simulated expert tunes the presets, rules R1-R8 are fitted, the
autotune is checked."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import time
from pathlib import Path

from positioner_autotune.rules import (
    BASES,
    DEFAULT_MODEL,
    EXPERT_COLUMNS,
    EXPERT_TABLE_KIND,
    MODELS,
    RULES_KIND,
    RulesError,
    dump_rules,
)
from positioner_bringup.errors import CommandError
from positioner_bringup.commands.fit_rules import format_quality
from positioner_bringup.commands.outputs import add_force_option, check_outputs, command_error
from positioner_lab.calibration import RESPONSE_RATIO_LIMIT, Calibration, calibrate
from positioner_lab.calibration_plots import plot_paths, write_plots
from positioner_lab.errors import ExpertError
from positioner_lab.plots import FIGURE_KIND
from positioner_runtime.errors import FileError
from positioner_runtime.files import write_owned
from positioner_sim.model import SimError
from positioner_sim.presets import preset_names


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'calibrate',
        help='simulated expert tuning of the presets, rules R1-R8 fitted to it, autotune checked',
        description='For each preset: the expert search in virtual time (the fastest kp, Ti, Td, '
        'Tr meeting '
        'criteria (a)-(e)); then the fit of rules R1-R8 to the expert settings that meet them; '
        'then '
        'the autotune (Algorithm 1 + the rules) on every preset, with the fitted rules and with '
        'rules fitted without that preset (leave-one-out), judged by the same criteria and by its '
        f'response time against the expert\'s (at most {RESPONSE_RATIO_LIMIT:g}x).',
    )
    parser.add_argument(
        '--out', type=Path, metavar='RULES.yaml', help='write the fitted rules here'
    )
    parser.add_argument(
        '--plots', type=Path, metavar='DIR', help='write Figs. 10-17 and 21 as PNG files here'
    )
    parser.add_argument(
        '--expert-csv',
        type=Path,
        metavar='EXPERT.csv',
        help='write the expert table here (the input of positioner fit-rules)',
    )
    parser.add_argument(
        '--presets', nargs='+', metavar='NAME', help='presets to calibrate on (default: all ten)'
    )
    parser.add_argument(
        '--model',
        choices=tuple(MODELS),
        default=DEFAULT_MODEL,
        help=f"rule shapes (default {DEFAULT_MODEL!r}: power laws, kp level above a corner time "
        "and "
        "proportional to T below it; 'paper' is section 5.2's)",
    )
    parser.add_argument(
        '--basis',
        choices=BASES,
        default='both',
        help="rules basis of the autotune checks (default 'both')",
    )
    parser.add_argument('--no-check', action='store_true', help='skip the autotune checks')
    parser.add_argument('--seed', type=int, default=0, help='sensor noise seed (default 0)')
    add_force_option(parser)
    parser.set_defaults(run=run)


def format_experts(calibration: Calibration) -> str:
    """The expert's settings, response time and margins per actuator."""
    lines = [
        f"{'actuator':20} {'T_up_s':>7} {'T_down_s':>8} {'kp':>6} {'ti_s':>8} {'td_s':>7} "
        f"{'tr_s':>7} "
        f"{'resp_s':>7}  {'(a)':>5} {'(b)':>5} {'(c)%':>6} {'(d)%':>6} {'(e)':>5} {'(e)%':>6} "
        f"{'(e)%':>6}  pass"
    ]
    for expert in calibration.experts:
        s, m, i = expert.settings, expert.acceptance.margins, expert.identified
        lines.append(
            f'{expert.actuator:20} {i.t_up_s:7.3f} {i.t_down_s:8.3f} {s.kp:6.3g} {s.ti_s:8.4g} '
            f'{s.td_s:7.3g} '
            f'{s.tr_s:7.3g} {expert.response_time_s:7.3f}  {m.a_hold_fraction:5.2f} '
            f'{m.b_hold_fraction:5.2f} '
            f'{m.c_overshoot_pct:6.3f} {m.d_ss_error_pct:6.3f} {m.e_hold_fraction:5.2f} '
            f"{m.e_overshoot_pct:6.3f} {m.e_ss_error_pct:6.3f}  {'yes' if expert.passed else 'NO'}"
        )
    lines.append(
        'margins: (a), (b), (e) part of a hold left after settling into +-0.5 %; (c), (d), (e) % '
        'left to '
        'the overshoot (0.5 %) and steady-state error (0.1 %) limits; (e) at supply 80 and 120 %'
    )
    return '\n'.join(lines)


def format_checks(calibration: Calibration) -> str:
    """The autotune per actuator: its settings, response against the expert's, failures."""
    lines = [
        f"{'actuator':20} {'rules':13} {'kp':>6} {'ti_s':>8} {'td_s':>7} {'tr_s':>7} "
        f"{'resp_s':>7} "
        f"{'x expert':>8} {'failed steps':>12}  pass"
    ]
    loo = {check.test.actuator: check for check in calibration.leave_one_out}
    for check in calibration.checks:
        for label, c in (('fitted', check), ('leave-one-out', loo.get(check.test.actuator))):
            if c is None:
                continue
            s = c.test.settings
            lines.append(
                f'{c.test.actuator:20} {label:13} {s.kp:6.3g} {s.ti_s:8.4g} {s.td_s:7.3g} '
                f'{s.tr_s:7.3g} '
                f'{c.test.acceptance.response_time_s:7.3f} {c.response_ratio:8.2f} '
                f"{c.test.acceptance.failures:12d}  {'yes' if c.passed else 'NO'}"
            )
    return '\n'.join(lines)


def write_expert_csv(calibration: Calibration, path: Path, *, force: bool = False) -> None:
    """The fitted rows, in the format positioner fit-rules reads (it then fits the same rules),
    marked as positioner's expert table (positioner_runtime.files.write_owned)."""
    excluded = [e.actuator for e in calibration.experts if not e.passed]
    stream = io.StringIO(newline='')
    stream.write(
        '# simulated expert settings (positioner calibrate)'
        + (f"; not meeting (a)-(e), so left out: {', '.join(excluded)}" if excluded else '')
        + '\n'
    )
    writer = csv.writer(stream)
    writer.writerow(EXPERT_COLUMNS)
    for row in calibration.rows:
        values = dataclasses.astuple(row)
        writer.writerow([values[0], *(f'{value:.6g}' for value in values[1:])])
    write_owned(path, stream.getvalue(), EXPERT_TABLE_KIND, force=force)


def check_calibrate_outputs(args: argparse.Namespace) -> None:
    """Every output refused before the calibration (minutes) rather than after it; a --plots
    folder still to be created holds nothing to overwrite."""
    if args.out is not None:
        check_outputs([args.out], RULES_KIND, force=args.force)
    if args.expert_csv is not None:
        check_outputs([args.expert_csv], EXPERT_TABLE_KIND, force=args.force)
    if args.plots is not None and (args.plots.exists() or args.plots.is_symlink()):
        if not args.plots.is_dir():
            raise CommandError(f'--plots {args.plots} is not a folder')
        check_outputs(plot_paths(args.plots, not args.no_check), FIGURE_KIND, force=args.force)


def run(args: argparse.Namespace) -> int:
    known = {name.lower(): name for name in preset_names()}
    unknown = [name for name in args.presets or () if name.strip().lower() not in known]
    if unknown:
        raise CommandError(
            f"unknown preset(s) {', '.join(unknown)}; valid: {', '.join(preset_names())}"
        )
    presets = [known[name.strip().lower()] for name in args.presets] if args.presets else None
    check_calibrate_outputs(args)
    started = time.monotonic()
    try:
        calibration = calibrate(
            presets,
            model=args.model,
            basis=args.basis,
            seed=args.seed,
            check=not args.no_check,
            say=lambda line: print(f'[{time.monotonic() - started:6.1f} s] {line}', flush=True),
        )
    except (RulesError, ExpertError, SimError) as err:
        raise CommandError(str(err)) from err
    print('\nexpert settings\n' + format_experts(calibration))
    print(
        f'\nrules fitted to {len(calibration.rows)} experts, model {args.model!r}\n'
        + format_quality(calibration.quality)
    )
    if calibration.checks:
        print(
            '\nautotune checks (Algorithm 1 on the noisy actuator, then the rules, basis '
            f'{args.basis!r})\n' + format_checks(calibration)
        )
    try:
        if args.out is not None:
            dump_rules(calibration.rules, args.out, force=args.force)
            print(f'wrote {args.out}')
        if args.expert_csv is not None:
            write_expert_csv(calibration, args.expert_csv, force=args.force)
            print(f'wrote {args.expert_csv}')
        if args.plots is not None:
            for path in write_plots(calibration, args.plots, force=args.force):
                print(f'wrote {path}')
    except FileError as err:
        raise command_error(err) from None
    except OSError as err:  # the --plots folder could not be created
        raise CommandError(f'--plots {args.plots}: {err.strerror or err}') from None
    print(
        f"calibration {'passes' if calibration.passed else 'FAILS'} in "
        f"{time.monotonic() - started:.0f} s"
    )
    return 0 if calibration.passed else 1
