"""PNG figures of a calibration, after the paper's Figs. 10-17 (each setting against T_up and
against T_down, with the fitted rule) and Fig. 21 (autotune time against the chamber volume).

Drawn on matplotlib's Agg canvas directly, without pyplot, and written as
:mod:`positioner_lab.plots` writes its figures (marked, atomically, only over positioner's own).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from positioner_autotune.rules import RULE_NAMES, SETTINGS
from positioner_lab.calibration import Calibration, expert_row
from positioner_lab.plots import FIGURE_KIND, save_figure
from positioner_lab.reference import FIG21_POINTS, fig21_tuning_time_s
from positioner_runtime.files import check_output
from positioner_sim.presets import load_preset

LABELS = {
    'kp': 'proportional gain kp',
    'ti_s': 'integral time Ti, s',
    'td_s': 'derivative time Td, s',
    'tr_s': 'ramp time Tr, s',
}
AXES = {'up': 'effective time constant T_up, s', 'down': 'effective time constant T_down, s'}


def figure_number(basis: str, setting: str) -> int:
    """Figs. 10-17 show R1-R8 in order: Fig. 10 is R1 (kp against T_up), Fig. 17 R8 (Tr against
    T_down)."""
    return 9 + int(RULE_NAMES[basis, setting][1:])


def plot_rule(
    calibration: Calibration, basis: str, setting: str, png: str | Path, *, force: bool = False
) -> Path:
    """One setting of the experts against one time constant, log-log, with the fitted law."""
    law = (calibration.rules.up if basis == 'up' else calibration.rules.down)[setting]
    stat = calibration.quality.stat(basis, setting)
    fitted = {row.actuator for row in calibration.rows}
    rows = [expert_row(expert) for expert in calibration.experts]
    t = np.array([getattr(row, f't_{basis}_s') for row in rows])
    y = np.array([getattr(row, setting) for row in rows])
    used = np.array([row.actuator in fitted for row in rows])
    fig = Figure(figsize=(7, 5), layout='constrained')
    ax = fig.add_subplot()
    ax.scatter(t[used], y[used], color='tab:blue', zorder=3, label='expert (fitted)')
    if (~used).any():
        ax.scatter(
            t[~used],
            y[~used],
            facecolors='none',
            edgecolors='tab:red',
            zorder=3,
            label='expert missing a criterion (not fitted)',
        )
    for ti, yi, row in zip(t, y, rows):
        ax.annotate(
            row.actuator, (ti, yi), fontsize='x-small', xytext=(3, 3), textcoords='offset points'
        )
    span = np.geomspace(t.min() / 1.5, t.max() * 1.5, 200)
    ax.plot(
        span,
        [law(value) for value in span],
        color='k',
        lw=1.0,
        label=f'{stat.rule}: {law.kind} a={law.a:.4g}'
        + ('' if law.kind == 'proportional' else f' b={law.b:.4g}')
        + f' (r2 {stat.r2:.3f}, rms {100.0 * stat.rms_rel_error:.0f} %)',
    )
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel(AXES[basis])
    ax.set_ylabel(LABELS[setting])
    ax.set_title(
        f'Fig. {figure_number(basis, setting)}: {LABELS[setting]} against T_{basis} (simulated '
        'expert)'
    )
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(loc='best', fontsize='small')
    return save_figure(fig, png, force=force)


def plot_tuning_time(calibration: Calibration, png: str | Path, *, force: bool = False) -> Path:
    """The autotune's Algorithm 1 duration (virtual time) against the chamber volume, with Fig.
    21's line."""
    volumes = np.array(
        [load_preset(check.test.actuator).volume_dm3 for check in calibration.checks]
    )
    durations = np.array([check.test.identified.duration_s for check in calibration.checks])
    fig = Figure(figsize=(7, 5), layout='constrained')
    ax = fig.add_subplot()
    ax.scatter(
        volumes, durations, color='tab:blue', zorder=3, label='simulated autotune (Algorithm 1)'
    )
    for volume, duration, check in zip(volumes, durations, calibration.checks):
        ax.annotate(
            check.test.actuator,
            (volume, duration),
            fontsize='x-small',
            xytext=(3, 3),
            textcoords='offset points',
        )
    span = np.linspace(0.0, max(volumes.max(), FIG21_POINTS[-1][0]) * 1.05, 50)
    ax.plot(
        span,
        [fig21_tuning_time_s(v) for v in span],
        color='k',
        lw=1.0,
        ls='--',
        label="paper's Fig. 21",
    )
    ax.set_xlabel('chamber volume, dm3')
    ax.set_ylabel('autotune time, s')
    ax.set_title('Fig. 21: overall tuning time against the chamber volume')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best', fontsize='small')
    return save_figure(fig, png, force=force)


def plot_paths(directory: str | Path, checks: bool) -> list[Path]:
    """Where :func:`write_plots` draws in ``directory``: fig10..fig17 (the rules) and, with
    autotune ``checks``, fig21."""
    directory = Path(directory)
    return [
        directory / f'fig{figure_number(basis, setting)}_{setting}_vs_t_{basis}.png'
        for setting in SETTINGS
        for basis in ('up', 'down')
    ] + ([directory / 'fig21_tuning_time.png'] if checks else [])


def write_plots(
    calibration: Calibration, directory: str | Path, *, force: bool = False
) -> list[Path]:
    """fig10..fig17 (the rules) and, with autotune checks, fig21 as PNG files in ``directory``
    (created if need be); every path is checked before the first is drawn
    (positioner_runtime.files.FileError)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = plot_paths(directory, bool(calibration.checks))
    for path in paths:
        check_output(path, FIGURE_KIND, force=force)
    rules = [(basis, setting) for setting in SETTINGS for basis in ('up', 'down')]
    for (basis, setting), path in zip(rules, paths):
        plot_rule(calibration, basis, setting, path, force=force)
    if calibration.checks:
        plot_tuning_time(calibration, paths[-1], force=force)
    return paths
