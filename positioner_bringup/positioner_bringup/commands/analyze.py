"""``positioner analyze``: what a recorded cell bag holds: autotune experiments, steps, static
characteristic, and the valve diagnostics' alarms (the controller's detector core replayed over the
states)."""

from __future__ import annotations

import argparse
import json
import math

from positioner_bringup.commands.outputs import add_force_option, check_outputs, command_error
from positioner_bringup.errors import CommandError
from positioner_controller.diagnostics import DiagnosticThresholds, Level
from positioner_lab.bag_analysis import BagReport, analyze_recording
from positioner_lab.diagnostics_replay import DiagnosticsReplay, replay_diagnostics
from positioner_lab.errors import BagAnalysisError
from positioner_lab.metrics import OVERSHOOT_LIMIT_PCT, SS_ERROR_LIMIT_PCT
from positioner_lab.recording import load_recording
from positioner_runtime.errors import FileError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'analyze',
        help='analyse a recorded bag: identification, step responses, hysteresis (no ROS)',
        description='Replay the autotune experiments of a bag through the same identification '
        'core, measure '
        'every command step in AUTO (overshoot, steady-state error, T63, settling), where the '
        'command sweeps up and down, the static characteristic and its hysteresis, and run the '
        "controller's valve diagnostics over the states (each alarm with its time; thresholds "
        'scaled from the last identification in the bag, else the defaults).',
    )
    parser.add_argument(
        'bag', metavar='BAG', help='rosbag2 bag directory (MCAP or sqlite3), or its storage file'
    )
    parser.add_argument(
        '-n', '--namespace', help='namespace of the cell (needed when the bag holds several)'
    )
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument(
        '--plot',
        metavar='PNG',
        help='write the time series here, the other figures beside it '
        '(<stem>_responses.png, <stem>_static.png); only new files or figures positioner drew',
    )
    add_force_option(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.plot:  # the siblings are known after the analysis; write_figures checks them too
        from positioner_lab.plots import FIGURE_KIND

        check_outputs([args.plot], FIGURE_KIND, force=args.force, inputs=[args.bag])
    try:
        rec = load_recording(args.bag, args.namespace)
    except BagAnalysisError as err:
        raise CommandError(str(err)) from err
    report = analyze_recording(rec)
    alarms = replay_diagnostics(rec, thresholds_for(report))
    figures = []
    if args.plot:
        from positioner_lab.plots import (
            write_figures,
        )  # matplotlib only when figures are asked for

        try:
            figures = [
                str(path) for path in write_figures(rec, report, args.plot, force=args.force)
            ]
        except FileError as err:
            raise command_error(err) from None
        except BagAnalysisError as err:
            raise CommandError(f'cannot write the figures at {args.plot}: {err}') from err
    if args.json:
        print(
            json.dumps(
                {
                    **report.as_dict(),
                    'diagnostics': alarms.as_dict(report.start_s),
                    **({'figures': figures} if args.plot else {}),
                },
                indent=2,
            )
        )
    else:
        print(
            '\n'.join(
                format_report(report)
                + format_alarms(alarms, report.start_s)
                + [f'figure   {path}' for path in figures]
            )
        )
    return 0


def thresholds_for(report: BagReport) -> DiagnosticThresholds:
    """Scaled from the last successful identification in the bag, as the autotune sets the
    controller's."""
    results = [e.result for e in report.experiments if e.result is not None]
    if not results:
        return DiagnosticThresholds()
    return DiagnosticThresholds.for_time_constants(results[-1].t_up_s, results[-1].t_down_s)


def format_alarms(replay: DiagnosticsReplay, t0_s: float) -> list[str]:
    """The counters and alarm count, then each level change of the replayed detectors (s since the
    first state)."""
    raised = [e for e in replay.events if e.level > Level.OK]
    lines = [
        f'diagnostics (the controller\'s detectors replayed): {len(raised) or "no"} '
        f'alarm{"" if len(raised) == 1 else "s"}, {replay.total_travel_pct / 100.0:.2f} strokes '
        'of total '
        f'travel, {replay.reversals} reversals'
    ]
    for e in replay.events:
        lines.append(
            f'  {e.t_s - t0_s:8.2f} s  {e.detector:<16} {e.level.name:<5}  '
            f'{e.message if e.level > Level.OK else "cleared"}'
        )
    return lines


def _number(value: float, spec: str) -> str:
    """``value`` formatted, or a dash of the same width where it was never reached (nan)."""
    text = format(value, spec) if math.isfinite(value) else '-'
    return text.rjust(len(format(0.0, spec)))


def format_report(report: BagReport) -> list[str]:
    """The report as lines of text; times are seconds since the recording's first actuator
    state."""
    t0 = report.start_s
    lines = [
        f'bag      {report.path} (namespace {report.namespace or "/"}, {report.duration_s:.2f} s '
        f'from stamp {t0:.3f} s)',
        '         ' + ', '.join(f'{topic} {count}' for topic, count in report.counts.items()),
    ]
    if report.skipped:
        lines.append(
            f'skipped  {sum(report.skipped.values())} malformed messages (not decodable or '
            'holding values no live node publishes): '
            + ', '.join(f'{topic} {count}' for topic, count in report.skipped.items())
        )
    lines.append(f'experiments (Algorithm 1 replayed): {len(report.experiments) or "none"}')
    for number, e in enumerate(report.experiments, start=1):
        where = f'  {number:<3} at {e.t_start_s - t0:8.2f} s'
        if e.result is None:
            lines.append(f'{where}  failed, {e.failure.value}: {e.message}')
        else:
            r = e.result
            lines.append(
                f'{where}  T_up {r.t_up_s:.4f} s  T_down {r.t_down_s:.4f} s  x1 {r.x1_mm:.3f} mm  '
                f'x2 {r.x2_mm:.3f} mm  ({r.method}, {r.duration_s:.2f} s)'
            )
    lines.append(f'steps in AUTO: {len(report.steps) or "none"}')
    if report.steps:
        lines.append(
            f'  (pass: aperiodic, overshoot < {OVERSHOOT_LIMIT_PCT:g} %, |ss error| <= '
            f'{SS_ERROR_LIMIT_PCT:g} %, settled)'
        )
        lines.append(
            '  #       at s   from -> to %  overshoot %  ss error %    T63 s  settle s  '
            'aperiodic  pass'
        )
        for number, step in enumerate(report.steps, start=1):
            m = step.metrics
            lines.append(
                f'  {number:<3} {m.t0_s - t0:8.2f}  {m.from_pct:5.1f} -> {m.to_pct:5.1f}  '
                f'{_number(m.overshoot_pct, "11.3f")}  {_number(m.ss_error_pct, "10.3f")}  '
                f'{_number(m.t63_s, "7.3f")}  {_number(m.settle_s, "8.3f")}  '
                f'{"yes" if m.aperiodic else "no":9}  {"yes" if m.passes() else "no"}'
            )
    static = report.static
    if static is None:
        lines.append('static characteristic: none (no sweep of the command up and down)')
    else:
        lines.append(
            f'static characteristic: {len(static.command_up_pct)} rising, '
            f'{len(static.command_down_pct)} '
            f'falling levels, {static.t_start_s - t0:.2f}..{static.t_end_s - t0:.2f} s'
        )
        lines.append(
            f'  hysteresis {static.hysteresis_pct:.3f} % at {static.hysteresis_at_pct:.1f} %, '
            f'max deviation from the ideal line {static.max_deviation_pct:.3f} %'
        )
    return lines
