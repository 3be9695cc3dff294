"""Cost of one PositionerController.update() against the 2.5 ms control period.

Baseline, measured in the same run: the bare PI arithmetic of one cycle as a plain Python loop (no
validation, ramp, modes or records), so the ratio is what the core's checks and structure cost.
Run: ``source ./env.sh && python benchmarks/bench_controller.py``
"""

from __future__ import annotations

import argparse
import math
import time

from figures import Figure, add_json_option, write_json

from positioner_controller.pid import PidSettings, PositionerController

CYCLES = 200_000
PERIOD_S = 0.0025
SETTINGS = PidSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=15.2, x1_mm=0.0, x2_mm=20.0)


def closed_loop_core() -> float:
    """Seconds for CYCLES updates of the core on a first-order plant."""
    controller = PositionerController(SETTINGS)
    a, y = math.exp(-PERIOD_S / 2.0), 0.1
    started = time.perf_counter()
    for k in range(CYCLES):
        drive = controller.update(PERIOD_S, 30.0 if (k // 4000) % 2 else 70.0, 20.0 * y).drive
        y = a * y + (1.0 - a) * drive
    return time.perf_counter() - started


def closed_loop_baseline() -> float:
    """Seconds for CYCLES bare PI cycles (P, I, clip) on the same plant."""
    kp, ki = SETTINGS.kp, SETTINGS.kp * PERIOD_S / SETTINGS.ti_s
    a, y, integral = math.exp(-PERIOD_S / 2.0), 0.1, 0.0
    started = time.perf_counter()
    for k in range(CYCLES):
        error = (0.3 if (k // 4000) % 2 else 0.7) - y
        integral += ki * error
        drive = min(max(kp * error + integral, -1.0), 1.0)
        y = a * y + (1.0 - a) * drive
    return time.perf_counter() - started


def set_settings_cost() -> float:
    """Seconds for one bumpless set_settings() call, averaged."""
    controller = PositionerController(SETTINGS)
    controller.update(PERIOD_S, 50.0, 5.0)
    other = SETTINGS.replace(kp=5.0)
    started = time.perf_counter()
    for k in range(CYCLES // 10):
        controller.set_settings(other if k % 2 else SETTINGS)
    return (time.perf_counter() - started) / (CYCLES // 10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    add_json_option(parser)
    args = parser.parse_args()
    core_s = min(closed_loop_core() for _ in range(3))
    base_s = min(closed_loop_baseline() for _ in range(3))
    per_update_us = 1e6 * core_s / CYCLES
    print(
        f'update():          {per_update_us:.2f} us/cycle '
        f'({100.0 * per_update_us * 1e-6 / PERIOD_S:.2f} % of the 2.5 ms period)'
    )
    print(
        f'bare PI baseline:  {1e6 * base_s / CYCLES:.2f} us/cycle; core / baseline = '
        f'{core_s / base_s:.1f}x'
    )
    print(f'set_settings():    {1e6 * set_settings_cost():.2f} us/call')
    print(f'max rate one core: {CYCLES / core_s / 1e3:.0f} kHz of updates')
    write_json(
        args.json,
        [Figure('controller update() us/cycle', per_update_us, baseline=1e6 * base_s / CYCLES)],
    )


if __name__ == '__main__':
    main()
