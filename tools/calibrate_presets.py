#!/usr/bin/env python3
"""Calibrate the conductances of the Table 1 presets so that Algorithm 1 measures Table 2.

For every preset, 2-D root finding (Broyden, on log C_charge and log C_discharge, starting from the
Jacobian -I of T ~ 1/C) drives the noise-free Algorithm 1 of the autotune core, run on the
simulator in virtual time, to the Table 2 T_up / T_down. Prints measured vs Table 2 for the current
data file, then the calibrated values; `--write` stores them in positioner_sim/data/presets.yaml
(calibration section only).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import numpy as np

from positioner_autotune.identification import IdentificationResult
from positioner_lab.virtual import identify_actuator
from positioner_runtime.files import write_atomic
from positioner_sim.model import ActuatorParams, with_overrides
from positioner_sim.presets import PresetInfo, load_preset, preset_table

SOURCE_DATA_FILE = (
    Path(__file__).resolve().parents[1] / 'positioner_sim/positioner_sim/data/presets.yaml'
)
"""The repository's data file (the tool measures the installed package: `make setup` after
--write)."""

TOLERANCE = 0.002
"""Calibration stops when both time constants are within this relative error."""


def measure(params: ActuatorParams) -> IdentificationResult:
    """Algorithm 1 (the autotune's own core) on a fresh noise-free simulator of params."""
    return identify_actuator(params, noise=False)


def calibrate(
    params: ActuatorParams, t_up_s: float, t_down_s: float, max_iterations: int = 20
) -> tuple[ActuatorParams, IdentificationResult]:
    """Conductances (charge, discharge) for which Algorithm 1 measures (t_up_s, t_down_s).

    Broyden's method on log C -> log T, started from d log T / d log C = -I.
    """
    target = np.log([t_up_s, t_down_s])
    log_c = np.log([params.charge_conductance_dm3_s_bar, params.discharge_conductance_dm3_s_bar])
    jacobian = -np.eye(2)

    def evaluate(
        log_conductance: np.ndarray,
    ) -> tuple[ActuatorParams, IdentificationResult, np.ndarray]:
        candidate = with_overrides(
            params,
            charge_conductance_dm3_s_bar=float(math.exp(log_conductance[0])),
            discharge_conductance_dm3_s_bar=float(math.exp(log_conductance[1])),
        )
        result = measure(candidate)
        return candidate, result, np.log([result.t_up_s, result.t_down_s]) - target

    candidate, result, residual = evaluate(log_c)
    for _ in range(max_iterations):
        if np.abs(residual).max() < TOLERANCE:
            return candidate, result
        step = -np.linalg.solve(jacobian, residual)
        log_c = log_c + step
        candidate, result, new_residual = evaluate(log_c)
        jacobian += np.outer(new_residual - residual - jacobian @ step, step) / (step @ step)
        residual = new_residual
    raise RuntimeError(f'{params.name}: calibration did not converge, residual {residual}')


def _row(info: PresetInfo, result: IdentificationResult) -> str:
    up_err = 100 * (result.t_up_s / info.t_up_s - 1)
    down_err = 100 * (result.t_down_s / info.t_down_s - 1)
    return (
        f'{info.name:22s} {result.t_up_s:7.3f} {info.t_up_s:6.2f} {up_err:+6.2f}  '
        f'{result.t_down_s:7.3f} {info.t_down_s:6.2f} {down_err:+6.2f}  '
        f'{result.t_down_s / result.t_up_s:5.2f} {info.t_down_s / info.t_up_s:5.2f}  '
        f'{result.duration_s:6.1f}'
    )


HEADER = (
    f'{"preset":22s} {"T_up":>7s} {"Tab2":>6s} {"err%":>6s}  {"T_down":>7s} {"Tab2":>6s} '
    f'{"err%":>6s}  {"ratio":>5s} {"Tab2":>5s}  {"alg1_s":>6s}'
)


def _write(calibrated: dict[str, ActuatorParams]) -> None:
    """Replace the two calibrated numbers of every preset in the data file, keeping its
    comments."""
    text = SOURCE_DATA_FILE.read_text(encoding='utf-8')
    for name, params in calibrated.items():
        for field in ('charge_conductance_dm3_s_bar', 'discharge_conductance_dm3_s_bar'):
            pattern = re.compile(
                rf'(- name: {re.escape(name)}\n(?:(?!- name:).*\n)*?\s+{field}: )'
                r'[0-9.eE+-]+'
            )
            text, count = pattern.subn(rf'\g<1>{getattr(params, field):.4g}', text)
            if count != 1:
                raise RuntimeError(f'{name}: {field} not found once in {SOURCE_DATA_FILE}')
    write_atomic(SOURCE_DATA_FILE, text.encode('utf-8'))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--write', action='store_true', help='store the calibrated conductances')
    args = parser.parse_args(argv)
    print('Algorithm 1 (noise-free) with the data file as it is:')
    print(HEADER)
    table = preset_table()
    for info in table:
        print(_row(info, measure(load_preset(info.name))))
    print('\nCalibrated (conductances in dm3/(s bar)):')
    print(HEADER + f'  {"C_chg":>6s} {"C_dis":>6s}')
    calibrated = {}
    for info in table:
        params, result = calibrate(load_preset(info.name), info.t_up_s, info.t_down_s)
        calibrated[info.name] = params
        print(
            _row(info, result) + f'  {params.charge_conductance_dm3_s_bar:6.3f} '
            f'{params.discharge_conductance_dm3_s_bar:6.3f}'
        )
    log_volume = np.log([info.volume_dm3 for info in table])
    for label, field in (
        ('charge', 'charge_conductance_dm3_s_bar'),
        ('discharge', 'discharge_conductance_dm3_s_bar'),
    ):
        log_c = np.log([getattr(calibrated[info.name], field) for info in table])
        print(
            f'{label}: geometric mean C = {math.exp(log_c.mean()):.3f} dm3/(s bar), '
            f'log-log slope against volume {np.polyfit(log_volume, log_c, 1)[0]:+.3f} '
            '(model.DEFAULT_CONDUCTANCE_DM3_S_BAR)'
        )
    if args.write:
        _write(calibrated)
        print(f'written to {SOURCE_DATA_FILE}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
