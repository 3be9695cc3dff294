"""What ``positioner hmi`` costs and how far its trend lags: a plant of N cells (8), the HMI on a
free port, then two phases of ``--duration`` seconds each:

1. the overview: one Server-Sent Events client on ``/events`` (as a browser on ``/``): the HMI
   process's CPU (% of one core) and the messages it sent;
2. the overview and one valve page's stream (``/events/valve/valve_01``), which also subscribes
   that valve's 400 Hz state: the CPU again, and the trend's lag, each message's arrival (wall
   clock) minus the stamp of the newest status point in it. The lag includes the stream's own
   period (VALVE_PERIOD_S, 0.2 s): the page is sent a batch five times a second by design.

A benchmark, not a test: it prints. ``python benchmarks/bench_hmi.py [--cells 8] [--duration 20]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import re
import subprocess
import tempfile
import time
from pathlib import Path

import aiohttp
import numpy as np
from bench_many_cells import cpu_seconds
from figures import Figure, add_json_option, write_json

from positioner_bringup.hmi.web import VALVE_PERIOD_S
from positioner_runtime.processes import stop_processes

START_S = 90.0


async def read_events(session: aiohttp.ClientSession, url: str, until_s: float, on_data) -> int:
    """Read the stream at ``url`` until the monotonic ``until_s``; ``on_data(payload, arrival)``
    for each message; the count."""
    count = 0
    async with session.get(url, timeout=aiohttp.ClientTimeout(total=None)) as response:
        while time.monotonic() < until_s:
            try:
                line = await asyncio.wait_for(
                    response.content.readline(), until_s - time.monotonic()
                )
            except TimeoutError:
                break
            if line.startswith(b'data: '):
                on_data(json.loads(line[6:]), time.time())
                count += 1
    return count


async def wait_for_cells(session, base: str, cells: int) -> None:
    deadline = time.monotonic() + START_S
    while time.monotonic() < deadline:
        async with session.get(f'{base}/api/cells') as response:
            rows = (await response.json())['cells']
        if len(rows) == cells and all(r['travel_pct'] is not None for r in rows):
            return
        await asyncio.sleep(0.5)
    raise SystemExit(f'the HMI did not show {cells} cells with statuses within {START_S:g} s')


async def measure(base: str, pid: int, cells: int, duration_s: float) -> dict:
    async with aiohttp.ClientSession() as session:
        await wait_for_cells(session, base, cells)
        # phase 1: the overview only
        start_cpu, start = cpu_seconds(pid), time.monotonic()
        overview = await read_events(
            session, f'{base}/events', start + duration_s, lambda _d, _t: None
        )
        overview_cpu = 100.0 * (cpu_seconds(pid) - start_cpu) / (time.monotonic() - start)
        # phase 2: the overview and a valve page
        lags: list[float] = []

        def on_valve(data: dict, arrival: float) -> None:
            points = data['trend']['status']
            if points:
                lags.append(arrival - points[-1][0])

        start_cpu, start = cpu_seconds(pid), time.monotonic()
        until = start + duration_s
        counts = await asyncio.gather(
            read_events(session, f'{base}/events', until, lambda _d, _t: None),
            read_events(session, f'{base}/events/valve/valve_01', until, on_valve),
        )
        both_cpu = 100.0 * (cpu_seconds(pid) - start_cpu) / (time.monotonic() - start)
    lag = np.array(lags[1:])  # the first holds the whole minute
    return {
        'overview_cpu': overview_cpu,
        'overview_rate': overview / duration_s,
        'both_cpu': both_cpu,
        'valve_rate': counts[1] / duration_s,
        'lag_median': float(np.median(lag)) if lag.size else float('nan'),
        'lag_p95': float(np.percentile(lag, 95)) if lag.size else float('nan'),
        'lag_max': float(lag.max()) if lag.size else float('nan'),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cells', type=int, default=8)
    parser.add_argument('--duration', type=float, default=20.0, help='seconds per phase')
    add_json_option(parser)
    args = parser.parse_args()
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
    plant = subprocess.Popen(
        ['positioner', 'plant', '--cells', str(args.cells)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    with tempfile.TemporaryDirectory() as scratch:
        hmi = subprocess.Popen(
            ['positioner', 'hmi', '--port', '0', '--db', str(Path(scratch) / 'hmi.sqlite')],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            found = re.search(r'serving (http://\S+)/ ', hmi.stdout.readline())
            if not found:
                raise SystemExit('positioner hmi did not start')
            result = asyncio.run(measure(found[1], hmi.pid, args.cells, args.duration))
        finally:
            stop_processes([hmi])
            stop_processes([plant])
    print(f'positioner hmi, {args.cells} cells, {args.duration:g} s per phase')
    print(
        f"  overview stream only:        HMI CPU {result['overview_cpu']:5.1f} % of a core, "
        f"{result['overview_rate']:.1f} messages/s"
    )
    print(
        f"  overview + valve page:       HMI CPU {result['both_cpu']:5.1f} % of a core, "
        f"valve stream {result['valve_rate']:.1f} messages/s"
    )
    print(
        f"  trend lag behind the cell:   median {result['lag_median'] * 1e3:.0f} ms, "
        f"p95 {result['lag_p95'] * 1e3:.0f} ms, max {result['lag_max'] * 1e3:.0f} ms "
        f'(the stream sends every {VALVE_PERIOD_S * 1e3:.0f} ms)'
    )
    write_json(
        args.json,
        [
            Figure(f'hmi CPU % ({args.cells} cells, overview)', result['overview_cpu'], '<= 10'),
            Figure(f'hmi CPU % ({args.cells} cells, + valve page)', result['both_cpu'], '<= 15'),
            Figure('hmi trend lag p95 s', result['lag_p95'], '<= 0.4'),
        ],
    )


if __name__ == '__main__':
    main()
