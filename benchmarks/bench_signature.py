"""The valve signature in virtual time on every Table 1 preset and a high-friction variant, against
the model.

For each actuator and noise seed: the hysteresis band (% of x1..x2), the friction (kPa, and N with
the preset's area) and the bench range at the stops the sweep measured, beside the values the
model's parameters give (test/positioner_autotune/test_signature.py derives them), the sweep's
simulated duration and the wall time it took.

    python benchmarks/bench_signature.py [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import time

from figures import Figure, add_json_option, write_json

from positioner_lab.virtual import signature
from positioner_sim.model import ActuatorSim, with_overrides
from positioner_sim.presets import load_preset, preset_names


def model_values(params) -> tuple[float, float, float, float]:
    """(band %, mean friction kPa, bench at the discharged and the charged stop kPa) of the
    model."""
    lo, hi = params.bench_kpa
    span_kpa = hi - lo
    travel = params.stop_charged_mm - params.stop_discharged_mm
    return (
        100 * params.hysteresis,
        params.hysteresis * span_kpa * travel / params.stroke_mm / 2,
        lo + span_kpa * params.stop_discharged_mm / params.stroke_mm,
        lo + span_kpa * params.stop_charged_mm / params.stroke_mm,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, nargs='+', default=[0], help='sensor noise seeds')
    add_json_option(parser)
    args = parser.parse_args()
    actuators = [load_preset(name) for name in preset_names()]
    sticky = with_overrides(
        load_preset('R1-400 Polna'),
        name='R1-400 h 8 % stiction 1.5',
        hysteresis=0.08,
        stiction_ratio=1.5,
    )
    print(
        f"{'actuator':26} {'seed':>4} {'band %':>7} {'model':>6} {'fric kPa':>8} {'model':>6} "
        f"{'fric N':>7} "
        f"{'bench kPa':>13} {'model':>13} {'start':>6} {'end':>6} {'sweep s':>7} {'wall s':>6}"
    )
    worst_band = worst_bench = 0.0
    for params in [*actuators, sticky]:
        band_model, friction_model, bench_lo, bench_hi = model_values(params)
        for seed in args.seeds:
            started = time.perf_counter()
            r = signature(ActuatorSim(params, seed=seed), area_cm2=params.area_cm2)
            wall_s = time.perf_counter() - started
            span_kpa = params.bench_kpa[1] - params.bench_kpa[0]
            if params is not sticky:
                worst_band = max(worst_band, abs(r.hysteresis_pct / band_model - 1))
                worst_bench = max(
                    worst_bench,
                    *(abs(m - e) / span_kpa for m, e in zip(r.bench_kpa, (bench_lo, bench_hi))),
                )
            print(
                f'{params.name:26} {seed:4d} {r.hysteresis_pct:7.3f} {band_model:6.2f} '
                f'{r.friction_kpa:8.3f} '
                f'{friction_model:6.2f} {r.friction_n:7.1f} '
                f'{r.bench_kpa[0]:6.1f}-{r.bench_kpa[1]:6.1f} '
                f'{bench_lo:6.1f}-{bench_hi:6.1f} {r.travel_start_kpa:6.1f} '
                f'{r.travel_end_kpa:6.1f} '
                f'{r.duration_s:7.1f} {wall_s:6.2f}'
            )
    print(
        f'presets: band within {100 * worst_band:.1f} % of the model, bench within '
        f'{100 * worst_bench:.2f} % '
        'of the span'
    )
    # the goals are the tolerances of test/positioner_autotune/test_signature.py
    write_json(
        args.json,
        [
            Figure('signature band vs the model, worst %', 100 * worst_band, '<= 10'),
            Figure(
                'signature bench range vs the model, worst % of span', 100 * worst_bench, '<= 1'
            ),
        ],
    )


if __name__ == '__main__':
    main()
