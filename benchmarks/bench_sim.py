#!/usr/bin/env python3
"""Speed of the actuator physics: one actuator at 400 Hz output, and a batch of N variants.

Each figure is printed with a baseline measured in the same run: scipy.integrate.solve_ivp on the
same model (same coefficients and ISO 6358 flows; friction as a Karnopp velocity band and the stops
as stiff contact springs, since an ODE solver cannot take the sub-step's set-valued forms). Goals:
one actuator >= 100x real time; a batch >= 1e7 plant sub-steps/s in total.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp

from figures import Figure, add_json_option, write_json

from positioner_sim.model import (
    _ARRAY_OPS,
    _FLOAT_OPS,
    DEFAULT_SUBSTEP_S,
    P_ATM_PA,
    R_AIR_J_KG_K,
    T0_K,
    ActuatorBatch,
    ActuatorSim,
    _coefficients,
    _iso6358,
    with_overrides,
)
from positioner_sim.presets import DEFAULT_PRESET, load_preset

PERIOD_S = 0.0025
SEGMENT_S = 5.0
"""The drive schedule: full charge for SEGMENT_S, then full discharge for SEGMENT_S."""


def drive_at(t_s: float) -> float:
    return 1.0 if t_s % (2 * SEGMENT_S) < SEGMENT_S else -1.0


def ivp_rhs(params: list, ops) -> Callable:
    """d[spool, p, y, v]/dt of the model for solve_ivp (states stacked as 4 rows of N)."""
    arrays = _coefficients(params)
    k = arrays._make(float(a[0]) for a in arrays) if ops is _FLOAT_OPS else arrays
    supply = P_ATM_PA + k.supply_pa
    stop_rate = 100 * k.rate_n_m
    stop_damping = (
        2 * np.sqrt(stop_rate * k.mass_kg)
        if ops is _ARRAY_OPS
        else 2 * (stop_rate * k.mass_kg) ** 0.5
    )
    band_m_s = 1e-4

    def rhs(_t: float, state: np.ndarray, u: float) -> np.ndarray:
        s, p, y, v = state.tolist() if ops is _FLOAT_OPS else state.reshape(4, -1)
        open_in = ops.maximum(s - k.dead_band, 0.0) / (1 - k.dead_band)
        open_out = ops.maximum(-s - k.dead_band, 0.0) / (1 - k.dead_band)
        q_net = _iso6358(ops, supply, p, open_in * k.charge_c, k.charge_b) - _iso6358(
            ops, p, P_ATM_PA, open_out * k.discharge_c + k.leak_c, k.discharge_b
        )
        volume = k.dead_volume_m3 + k.swept_area_m2 * y
        dp = (
            k.polytropic_exponent
            / volume
            * (R_AIR_J_KG_K * T0_K * q_net - p * k.swept_area_m2 * v)
        )
        force = k.area_m2 * (p - P_ATM_PA) - k.preload_n - k.rate_n_m * y
        force = force + stop_rate * (
            ops.maximum(k.y_lo_m - y, 0.0) - ops.maximum(y - k.y_hi_m, 0.0)
        )
        in_contact = (
            (y < k.y_lo_m) | (y > k.y_hi_m)
            if ops is _ARRAY_OPS
            else (y < k.y_lo_m or y > k.y_hi_m)
        )
        force = force - ops.where(in_contact, stop_damping * v, 0.0)
        stuck = ops.absolute(v) < band_m_s
        sliding = (force - k.damping_n_s_m * v - k.coulomb_n * ops.sign(v)) / k.mass_kg
        sticking = (force - ops.clip(force, -k.static_n, k.static_n)) / k.mass_kg
        dv = ops.where(stuck, sticking, sliding)
        ds = (u - s) / k.ip_lag_s
        if ops is _FLOAT_OPS:
            return np.array([ds, dp, v, dv])
        return np.concatenate([ds, dp, v, dv])

    return rhs


def tolerances(n: int) -> dict[str, object]:
    """solve_ivp tolerances per state kind: spool, pressure Pa, position m, velocity m/s."""
    return {'rtol': 1e-5, 'atol': np.repeat([1e-6, 1.0, 1e-7, 1e-5], n)}


def initial_state(params: list) -> np.ndarray:
    k = _coefficients(params)
    n = len(params)
    return np.concatenate([np.zeros(n), np.full(n, P_ATM_PA), k.y_lo_m, np.zeros(n)])


def time_ours_single(params, seconds: float) -> float:
    """Simulated seconds per wall second of ActuatorSim, drive set every 2.5 ms."""
    sim = ActuatorSim(params, seed=1)
    start = time.perf_counter()
    for i in range(round(seconds / PERIOD_S)):
        sim.set_drive(drive_at(i * PERIOD_S))
        sim.advance(PERIOD_S)
    return seconds / (time.perf_counter() - start)


def time_ivp_single(params, seconds: float, method: str, per_period: bool) -> float:
    """Simulated seconds per wall second of solve_ivp: restarted every 2.5 ms, or per segment."""
    rhs = ivp_rhs([params], _FLOAT_OPS)
    state = initial_state([params])
    start = time.perf_counter()
    t = 0.0
    while t < seconds - 1e-9:
        span_s = PERIOD_S if per_period else min(SEGMENT_S, seconds - t)
        t_eval = None if per_period else t + np.arange(1, round(span_s / PERIOD_S) + 1) * PERIOD_S
        sol = solve_ivp(
            rhs,
            (t, t + span_s),
            state,
            method=method,
            args=(drive_at(t),),
            t_eval=t_eval,
            **tolerances(1),
        )
        state = sol.y[:, -1]
        t += span_s
    return seconds / (time.perf_counter() - start)


def variants(n: int) -> list:
    """n variants of the default preset, conductances spread +-30 % (an expert-search batch)."""
    base = load_preset(DEFAULT_PRESET)
    rng = np.random.default_rng(0)
    return [
        with_overrides(
            base,
            charge_conductance_dm3_s_bar=base.charge_conductance_dm3_s_bar * f,
            discharge_conductance_dm3_s_bar=base.discharge_conductance_dm3_s_bar * g,
        )
        for f, g in rng.uniform(0.7, 1.3, (n, 2))
    ]


def time_ours_batch(n: int, seconds: float) -> float:
    """Plant sub-steps per wall second of ActuatorBatch (all actuators together)."""
    batch = ActuatorBatch(variants(n), seed=1)
    drive = np.ones(n)
    steps = round(seconds / PERIOD_S)
    start = time.perf_counter()
    for i in range(steps):
        batch.advance(PERIOD_S, drive * drive_at(i * PERIOD_S))
    return n * seconds / DEFAULT_SUBSTEP_S / (time.perf_counter() - start)


def time_ivp_batch(n: int, seconds: float, method: str) -> float:
    """solve_ivp (right-hand side vectorised over n actuators) in the same unit."""
    rhs = ivp_rhs(variants(n), _ARRAY_OPS)
    state = initial_state(variants(n))
    start = time.perf_counter()
    t = 0.0
    while t < seconds - 1e-9:
        span_s = min(SEGMENT_S, seconds - t)
        state = solve_ivp(
            rhs, (t, t + span_s), state, method=method, args=(drive_at(t),), **tolerances(n)
        ).y[:, -1]
        t += span_s
    return n * seconds / DEFAULT_SUBSTEP_S / (time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--batch', type=int, default=4096, help='actuators in the batch')
    parser.add_argument('--quick', action='store_true', help='shorter runs')
    add_json_option(parser)
    args = parser.parse_args()
    scale = 0.2 if args.quick else 1.0
    params = load_preset(DEFAULT_PRESET)
    print(
        f'{DEFAULT_PRESET}, sub-step {DEFAULT_SUBSTEP_S * 1e3:g} ms, output every '
        f'{PERIOD_S * 1e3:g} ms, drive +1 / -1 every {SEGMENT_S:g} s'
    )

    ours = time_ours_single(params, 20 * scale)
    print(f'\none actuator, ActuatorSim: {ours:8.1f} x real time (goal >= 100)')
    baselines = {}
    for method in ('RK45', 'LSODA'):
        restarted = baselines[method] = time_ivp_single(params, 2 * scale, method, per_period=True)
        segments = time_ivp_single(params, 20 * scale, method, per_period=False)
        print(
            f'  solve_ivp {method:5s} restarted every 2.5 ms: {restarted:8.2f} x real time, '
            f'ours / solve_ivp = {ours / restarted:6.2f}'
        )
        print(
            f'  solve_ivp {method:5s} once per 5 s segment:   {segments:8.2f} x real time, '
            f'ours / solve_ivp = {ours / segments:6.2f} (open loop only)'
        )

    ours_batch = time_ours_batch(args.batch, 2 * scale)
    print(f'\nbatch of {args.batch}, ActuatorBatch: {ours_batch:10.3g} sub-steps/s (goal >= 1e7)')
    for method, baseline_n in (('RK45', 256), ('LSODA', 32)):
        ivp_batch = baselines[f'batch {method}'] = time_ivp_batch(baseline_n, 10 * scale, method)
        print(
            f'  solve_ivp {method:5s} on {baseline_n:3d} actuators, once per segment: '
            f'{ivp_batch:10.3g} equivalent sub-steps/s, ours / solve_ivp = '
            f'{ours_batch / ivp_batch:6.1f}'
        )
    write_json(
        args.json,
        [
            Figure(
                'one actuator, x real time (baseline solve_ivp RK45 per 2.5 ms)',
                ours,
                '>= 100',
                baselines['RK45'],
            ),
            Figure(
                f'batch of {args.batch}, sub-steps/s (baseline solve_ivp RK45 on 256)',
                ours_batch,
                '>= 1e7',
                baselines['batch RK45'],
            ),
        ],
    )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
