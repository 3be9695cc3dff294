"""PNG figures of a recorded (or virtual) cell session, after the paper's Figs. 5, 18, 19 and 20.

Drawn on matplotlib's Agg canvas directly, without pyplot: no display needed, no global figure
state, so they are safe to draw from any thread. They draw what the analysis found (a
:class:`BagReport`) and never compute it again. Each PNG is written through
:func:`positioner_runtime.files.write_owned`: marked as positioner's figure, atomically, over a
file only if positioner drew it there (or ``force``), never over the recording it was drawn
from.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from positioner_autotune.signature import SignatureReport
from positioner_lab.bag_analysis import BagReport, ExperimentReport, normalised_responses
from positioner_lab.errors import BagAnalysisError
from positioner_lab.metrics import SS_ERROR_LIMIT_PCT
from positioner_lab.recording import Recording
from positioner_runtime.files import check_output, write_owned

SP_COLOUR, PV_COLOUR = 'green', 'red'  # Figs. 19 and 20
CHARGE_COLOUR, DISCHARGE_COLOUR = 'tab:blue', 'tab:red'
RISING_COLOUR, FALLING_COLOUR = 'tab:blue', 'tab:orange'
DPI = 100
#: The kind of file positioner_runtime.files marks a figure with (and replaces only if marked so).
FIGURE_KIND = 'figure'


def _title(rec: Recording) -> str:
    source = rec.path.name if rec.path is not None else 'virtual session'
    return f'{source}, namespace {rec.namespace}' if rec.namespace else source


def render_png(fig: Figure) -> bytes:
    """``fig`` as PNG bytes."""
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format='png', dpi=DPI)
    return buffer.getvalue()


def save_figure(
    fig: Figure, png: str | Path, *, force: bool = False, inputs: Sequence[str | Path] = ()
) -> Path:
    """Write ``fig`` at ``png`` as positioner's figure (positioner_runtime.files.write_owned)."""
    png = Path(png)
    write_owned(png, render_png(fig), FIGURE_KIND, force=force, inputs=inputs)
    return png


def _inputs(rec: Recording) -> tuple[Path, ...]:
    return (rec.path,) if rec.path is not None else ()


def plot_time_series(
    rec: Recording, report: BagReport, png: str | Path, *, force: bool = False
) -> Path:
    """Setpoint (green) and travel (red) over time, the report's autotune experiments shaded (Figs.
    19, 20).

    Without ``positioner/status`` in the recording: the stem travel in mm.
    """
    fig = Figure(figsize=(10, 4.5), layout='constrained')
    ax = fig.add_subplot()
    t0, st = rec.start_s, rec.status
    if len(st):
        ax.plot(st.t_s - t0, st.command_pct, color='0.6', lw=0.8, ls='--', label='command (CV)')
        ax.plot(
            st.t_s - t0, st.setpoint_pct, color=SP_COLOUR, lw=1.2, label='SP (setpoint after ramp)'
        )
        ax.plot(st.t_s - t0, st.travel_pct, color=PV_COLOUR, lw=1.0, label='PV (travel)')
        ax.set_ylabel('% of the travel range x1..x2')
    else:
        ax.plot(rec.states.t_s - t0, rec.states.travel_mm, color=PV_COLOUR, lw=1.0, label='travel')
        ax.set_ylabel('travel, mm')
    for index, experiment in enumerate(report.experiments):
        ax.axvspan(
            experiment.t_start_s - t0,
            experiment.t_end_s - t0,
            color=CHARGE_COLOUR,
            alpha=0.12,
            label='autotune experiment' if index == 0 else None,
        )
    ax.set_xlabel(f'time since {t0:.3f} s, s')
    ax.set_title(_title(rec))
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best', fontsize='small')
    return save_figure(fig, png, force=force, inputs=_inputs(rec))


def plot_normalised_responses(
    rec: Recording, experiment: ExperimentReport, png: str | Path, *, force: bool = False
) -> Path:
    """Charge and discharge responses of one experiment over x1..x2, both from their onset (Fig.
    5)."""
    charge, discharge = normalised_responses(rec, experiment)
    result = experiment.result
    fig = Figure(figsize=(8, 4.5), layout='constrained')
    ax = fig.add_subplot()
    ax.plot(
        charge.t_s,
        charge.fraction,
        color=CHARGE_COLOUR,
        label=f'charge: T_up {result.t_up_s:.3f} s (dead time {charge.dead_time_s:.3f} s)',
    )
    ax.plot(
        discharge.t_s,
        discharge.fraction,
        color=DISCHARGE_COLOUR,
        label=f'discharge: T_down {result.t_down_s:.3f} s (dead time {discharge.dead_time_s:.3f} '
        's)',
    )
    ax.set_xlim(-0.05 * charge.t_s[-1], max(charge.t_s[-1], discharge.t_s[-1]))
    ax.set_ylim(-0.05, 1.1)
    ax.set_xlabel('time since the stem left its start by 1 % of x1..x2, s')
    ax.set_ylabel('travel, fraction of x1..x2 from the start')
    ax.set_title(
        f'{_title(rec)}: directionality (x1 {result.x1_mm:.2f} mm, x2 {result.x2_mm:.2f} mm)'
    )
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize='small')
    return save_figure(fig, png, force=force, inputs=_inputs(rec))


def plot_static(
    rec: Recording, report: BagReport, png: str | Path, *, force: bool = False
) -> Path:
    """The report's travel against command, rising and falling, and below it their deviation from
    the ideal line (Fig. 18)."""
    static = report.static
    if static is None:
        raise BagAnalysisError(
            f'{_title(rec)} holds no sweep of the command up and down: '
            'no static characteristic to plot'
        )
    fig = Figure(figsize=(7, 7), layout='constrained')
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    top.plot([0, 100], [0, 100], color='k', lw=0.8, ls='--', label='ideal')
    for command, travel, colour, label in (
        (static.command_up_pct, static.travel_up_pct, RISING_COLOUR, 'rising'),
        (static.command_down_pct, static.travel_down_pct, FALLING_COLOUR, 'falling'),
    ):
        top.plot(command, travel, color=colour, marker='.', ms=3, lw=1.0, label=f'command {label}')
        bottom.plot(command, travel - command, color=colour, marker='.', ms=3, lw=1.0)
    for level in (-SS_ERROR_LIMIT_PCT, SS_ERROR_LIMIT_PCT):
        bottom.axhline(level, color='0.5', lw=0.8, ls=':')
    low = min(static.command_up_pct[0], static.command_down_pct[0])
    high = max(static.command_up_pct[-1], static.command_down_pct[-1])
    top.set_xlim(low - 2, high + 2)
    top.set_ylim(low - 2, high + 2)
    top.set_ylabel('travel, %')
    top.set_title(
        f'{_title(rec)}: hysteresis {static.hysteresis_pct:.2f} % (at '
        f'{static.hysteresis_at_pct:.1f} %), '
        f'max deviation {static.max_deviation_pct:.2f} %',
        fontsize='medium',
    )
    top.legend(loc='upper left', fontsize='small')
    bottom.set_xlabel('command (CV), %')
    bottom.set_ylabel(f'travel - command, %\n(dotted: +-{SS_ERROR_LIMIT_PCT:g} %)')
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    return save_figure(fig, png, force=force, inputs=_inputs(rec))


def figure_paths(report: BagReport, png: str | Path) -> list[Path]:
    """Where :func:`write_figures` draws: the time series at ``png``; beside it
    ``<stem>_responses[_N].png`` per identified experiment and ``<stem>_static.png`` when there is
    a sweep."""
    png = Path(png)

    def beside(suffix: str) -> Path:
        return png.with_name(f'{png.stem}_{suffix}{png.suffix}')

    identified = sum(experiment.ok for experiment in report.experiments)
    return (
        [png]
        + [beside('responses' if n == 1 else f'responses_{n}') for n in range(1, identified + 1)]
        + ([beside('static')] if report.static is not None else [])
    )


def write_figures(
    rec: Recording, report: BagReport, png: str | Path, *, force: bool = False
) -> list[Path]:
    """Draw the figures at :func:`figure_paths`; every path is checked before the first is drawn,
    so a refused one (positioner_runtime.files.FileError) leaves nothing half written."""
    paths = figure_paths(report, png)
    for path in paths:
        check_output(path, FIGURE_KIND, force=force, inputs=_inputs(rec))
    plot_time_series(rec, report, paths[0], force=force)
    identified = [experiment for experiment in report.experiments if experiment.ok]
    for experiment, path in zip(identified, paths[1:]):
        plot_normalised_responses(rec, experiment, path, force=force)
    if report.static is not None:
        plot_static(rec, report, paths[-1], force=force)
    return paths


def plot_signature(
    report: SignatureReport,
    png: str | Path,
    title: str = 'valve signature',
    *,
    force: bool = False,
) -> Path:
    """The valve signature: travel against chamber pressure, rising and falling branches, with the
    band, the friction and the bench range marked (Fig. 18); beside it travel and pressure over the
    sweep (as Fig. 5 sets the two directions side by side). Without a pressure, the travel over
    time alone."""
    fig = Figure(figsize=(12, 4.8), layout='constrained')
    loop, sweep = fig.subplots(1, 2, width_ratios=(1.2, 1))
    up, down = report.rising, report.falling
    t0 = up.t_s[0] if len(up.t_s) else 0.0
    if report.hysteresis_pct is not None:
        loop.plot(
            up.pressure_kpa, up.travel_pct, color=RISING_COLOUR, lw=0.8, label='rising (charging)'
        )
        loop.plot(
            down.pressure_kpa,
            down.travel_pct,
            color=FALLING_COLOUR,
            lw=0.8,
            label='falling (discharging)',
        )
        low, high = report.bench_kpa
        loop.plot(
            [low, high],
            [0.0, 100.0],
            color='0.3',
            ls='--',
            lw=1.0,
            label=f'spring (mid-line): bench {low:.1f}-{high:.1f} kPa',
        )
        mid = 50.0
        p_mid = low + mid * report.spring_kpa_per_pct
        loop.annotate(
            '',
            xy=(p_mid + report.friction_kpa, mid),
            xytext=(p_mid - report.friction_kpa, mid),
            arrowprops=dict(arrowstyle='<->', color='k'),
        )
        loop.text(
            p_mid,
            mid + 3,
            f'2 x friction {2 * report.friction_kpa:.2f} kPa'
            + (f' ({report.friction_n:.0f} N each way)' if report.friction_n is not None else '')
            + f'\nband {report.hysteresis_pct:.2f} % of x1..x2',
            ha='right',
            va='bottom',
            fontsize='small',
        )
        for value, name in ((report.travel_start_kpa, 'start'), (report.travel_end_kpa, 'end')):
            if value is not None:
                loop.axvline(value, color=RISING_COLOUR, ls=':', lw=0.8)
                loop.text(
                    value,
                    102 if name == 'end' else -6,
                    f'travel {name} {value:.1f} kPa',
                    ha='center',
                    fontsize='x-small',
                    color=RISING_COLOUR,
                )
        loop.set_xlabel('chamber pressure, kPa (gauge)')
        loop.set_ylabel('travel, % of x1..x2')
        loop.legend(loc='lower right', fontsize='small')
        sweep_p = sweep.twinx()
        sweep_p.plot(up.t_s - t0, up.pressure_kpa, color='0.6', lw=0.6)
        sweep_p.plot(down.t_s - t0, down.pressure_kpa, color='0.6', lw=0.6)
        sweep_p.set_ylabel('chamber pressure, kPa (grey)')
    else:
        loop.text(
            0.5,
            0.5,
            f'no loop: {report.absent_reason}',
            ha='center',
            va='center',
            transform=loop.transAxes,
        )
        loop.set_axis_off()
    sweep.plot(up.t_s - t0, up.travel_pct, color=RISING_COLOUR, lw=1.0, label='rising')
    sweep.plot(down.t_s - t0, down.travel_pct, color=FALLING_COLOUR, lw=1.0, label='falling')
    sweep.set_xlabel('time since the rising ramp began, s')
    sweep.set_ylabel('travel, % of x1..x2')
    sweep.legend(loc='upper left', fontsize='small')
    for ax in (loop, sweep):
        ax.grid(True, alpha=0.3)
    fig.suptitle(
        f'{title}: x1 {report.x1_mm:.2f} mm, x2 {report.x2_mm:.2f} mm, ramp '
        f'{report.ramp_kpa_s:.2f} kPa/s, '
        f'{report.duration_s:.0f} s'
    )
    return save_figure(fig, png, force=force)
