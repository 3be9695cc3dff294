"""A quick pass of the benchmarks (``make bench``): each with short options, one table at the end.

Every benchmark runs as its own process, as it runs alone, with ``--json`` added; its printout goes
to a log of its own (the directory is printed first). The table gives each headline figure, its
value, its goal and the baseline the benchmark measured in the same run, where there is one, and
marks the goals missed. A benchmark is not a test: a missed goal is printed, not failed on; the
exit status is non-zero only when a benchmark did not run to its end. The quick options take about
10 minutes on a quiet 2-core machine; the benchmarks' defaults measure longer, and
``bench_two_hosts.sh`` (root, two network namespaces) is left out.

    python benchmarks/run_all.py [--only NAME ...] [--logs DIR]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from figures import Figure, read_json

HERE = Path(__file__).resolve().parent
QUICK = {
    'bench_controller': [],
    'bench_sim': ['--quick'],
    'bench_closed_loop': ['--quick'],
    'bench_autotune_duration': ['--seeds', '0'],
    'bench_signature': ['--seeds', '0'],
    'bench_diagnostics': ['--injections', '1'],
    'bench_diagnostics_cost': ['--seconds', '20'],
    'bench_cell_timing': ['--duration', '10', '--idle', '5', '--baseline'],
    'bench_command_flood': ['--duration', '5'],
    'bench_recorder': ['--duration', '20'],
    'bench_sim_time': ['--duration', '5'],
    'bench_discovery': ['--starts', '5'],
    'bench_sampler': ['--window', '10', '--runs', '3'],
    'bench_many_cells': ['--counts', '1,4', '--window', '12'],
    'bench_layouts': ['--rounds', '2', '--window', '10', '--settle', '12'],
    'bench_fleet': ['--actuators', 'AT63SR5 Air Torque,3271 Samson,R250 Polna,R1-400 Polna'],
    'bench_hmi': ['--duration', '10'],
}
"""Each benchmark's quick options, in the order they run (virtual time, then live cells)."""


def run(name: str, logs: Path) -> tuple[list[Figure] | None, float]:
    """Run one benchmark; its figures (None if it failed, saying why) and its wall time."""
    figures_path, log_path = logs / f'{name}.json', logs / f'{name}.log'
    command = [sys.executable, str(HERE / f'{name}.py'), *QUICK[name], '--json', str(figures_path)]
    started = time.monotonic()
    with open(log_path, 'w', encoding='utf-8') as log:
        log.write(' '.join(command) + '\n')
        log.flush()
        rc = subprocess.run(
            command, stdout=log, stderr=subprocess.STDOUT, cwd=HERE.parent
        ).returncode
    wall_s = time.monotonic() - started
    if rc != 0 or not figures_path.exists():
        tail = log_path.read_text(encoding='utf-8').splitlines()[-15:]
        print(
            f'{name} FAILED (exit status {rc}, {wall_s:.0f} s); the end of {log_path}:', flush=True
        )
        print('\n'.join(f'    {line}' for line in tail), flush=True)
        return None, wall_s
    print(f'{name}: {wall_s:.0f} s', flush=True)
    return read_json(str(figures_path)), wall_s


def number(value: float | None) -> str:
    """Counts as integers, the rest to 4 significant digits."""
    if value is None:
        return ''
    if not math.isnan(value) and value == int(value) and abs(value) < 1e6:
        return str(int(value))
    return f'{value:.4g}'


def table(rows: list[tuple[str, Figure]]) -> str:
    """A line a figure: benchmark, figure, value, goal, baseline, and MISSED where it is."""
    header = ('benchmark', 'figure', 'value', 'goal', 'baseline', '')
    cells = [header] + [
        (
            bench,
            f.name,
            number(f.value),
            f.goal,
            number(f.baseline),
            'MISSED' if f.met() is False else '',
        )
        for bench, f in rows
    ]
    widths = [max(len(row[k]) for row in cells) for k in range(len(header))]
    lines = [
        '  '.join(
            cell.ljust(w) if k < 2 else cell.rjust(w) if k < 5 else cell
            for k, (cell, w) in enumerate(zip(row, widths))
        ).rstrip()
        for row in cells
    ]
    lines.insert(1, '-' * len(lines[0]))
    return '\n'.join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--only',
        nargs='+',
        choices=list(QUICK),
        metavar='NAME',
        help=f'run only these ({", ".join(QUICK)})',
    )
    parser.add_argument(
        '--logs', type=Path, help='directory of the logs (default: a new temporary one)'
    )
    args = parser.parse_args()
    logs = args.logs or Path(tempfile.mkdtemp(prefix='positioner_bench_'))
    logs.mkdir(parents=True, exist_ok=True)
    names = args.only or list(QUICK)
    load = ', '.join(f'{v:.2f}' for v in os.getloadavg())
    print(
        f'{len(names)} benchmarks, quick options; {os.cpu_count()} cores, load average {load}; '
        f'logs in {logs}',
        flush=True,
    )
    started = time.monotonic()
    rows, failed = [], []
    for name in names:
        figures, _ = run(name, logs)
        if figures is None:
            failed.append(name)
        else:
            rows += [(name.removeprefix('bench_'), figure) for figure in figures]
    print()
    print(table(rows))
    missed = sum(figure.met() is False for _, figure in rows)
    load = ', '.join(f'{v:.2f}' for v in os.getloadavg())
    print(
        f'\n{len(rows)} figures, {missed} missing their goal; '
        f'{time.monotonic() - started:.0f} s in all, '
        f'load average now {load}' + (f'; FAILED to run: {", ".join(failed)}' if failed else '')
    )
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
