"""Plant layouts side by side: the CPU per cell of two or more plants running at once.

On a shared VM the CPU a cell costs moves by tens of per cent from one minute to the next (the same
tree's 8-cell plant measured 10.2 % and 17.3 % of a core per cell in runs a minute apart), more
than most changes to the cell move it, so runs one after the other compare the machine as much as
the layouts. Here the plants run at the same time, each on a ROS domain of its own, and each one's
CPU (its processes') is taken over the same seconds: whatever the machine does, it does to all of
them, and their ratio is the figure. Each round starts the plants in a rotated order, waits
``--settle`` seconds, measures ``--window`` seconds, and stops them.

The plants: this tree's `positioner plant` in its default layout (hosts of whole cells, one per
core) and, unless ``--no-by-kind``, with ``--by-kind``; with ``--baseline-tree DIR``, also that
checkout's own `positioner plant` (built, with its ``env.sh``), in its default layout: the figure
to beat. With ``--autotune`` every plant's cells are autotuned over and over from the start of the
round (that tree's `positioner autotune --all --no-apply`, all at once), so that the figure is the
CPU per cell while the cells autotune; the commands' own processes are not counted. The machine
must hold them all: 3 plants of 3 idle cells (the default) take about one core.

    python benchmarks/bench_layouts.py [--cells 3] [--rounds 3] [--window 20] [--settle 15]
        [--baseline-tree ../before] [--no-by-kind] [--autotune]
"""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench_many_cells import cpu_seconds
from figures import Figure, add_json_option, write_json

ACTUATOR = 'AT63SR5 Air Torque'
ROOT = Path(__file__).resolve().parent.parent
#: Each plant's ROS domain: FIRST_DOMAIN, the next, ...
FIRST_DOMAIN = 60


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (a plant runner's hosts)."""
    found = []
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                fields = Path(f'/proc/{entry}/stat').read_text().rsplit(')', 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry))
    return found


def start_plant(tree: Path, domain: int, cells: int, options: str) -> subprocess.Popen:
    """``positioner plant`` of ``tree`` (its own env.sh) on ``domain``, in a session of its own."""
    return start_in(
        tree,
        domain,
        f'exec positioner plant --cells {cells} --actuators {shlex.quote(ACTUATOR)} {options}',
    )


def start_autotunes(tree: Path, domain: int, cells: int) -> subprocess.Popen:
    """``tree``'s ``positioner autotune`` of every cell on ``domain``, all at once, over and over
    (results not applied), in a session of its own."""
    return start_in(
        tree,
        domain,
        # the loop ends once the command it runs has ended on the SIGINT it got too
        f"trap 'exit 0' INT; while true; do positioner autotune --all --yes --no-apply "
        f'--concurrency {cells} --json; sleep 0.5; done',
    )


def start_in(tree: Path, domain: int, command: str) -> subprocess.Popen:
    """A shell running ``command`` with ``tree``'s env.sh on ``domain``, in a session of its
    own."""
    command = (
        f'. {shlex.quote(str(tree / "env.sh"))} >/dev/null 2>&1; export ROS_DOMAIN_ID={domain} '
        f'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; {command}'
    )
    return subprocess.Popen(
        ['bash', '-c', command],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def plant_cpu_s(hosts: list[int]) -> float:
    """CPU seconds of a plant's hosts so far (a host that ended counts what it had)."""
    total = 0.0
    for pid in hosts:
        try:
            total += cpu_seconds(pid)
        except OSError:
            pass
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cells', type=int, default=3, help='cells of each plant')
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--window', type=float, default=20.0, help='seconds measured a round')
    parser.add_argument(
        '--settle', type=float, default=15.0, help='seconds from the start to the window'
    )
    parser.add_argument(
        '--baseline-tree',
        type=Path,
        help='another checkout, built: its positioner plant runs beside as the baseline',
    )
    parser.add_argument('--no-by-kind', action='store_true', help='leave the by-kind plant out')
    parser.add_argument(
        '--autotune', action='store_true', help='autotune every cell over and over meanwhile'
    )
    add_json_option(parser)
    args = parser.parse_args()
    plants = [('whole cells', ROOT, '')]
    if not args.no_by_kind:
        plants.append(('by kind', ROOT, '--by-kind'))
    if args.baseline_tree is not None:
        if not (args.baseline_tree / 'env.sh').is_file():
            sys.exit(f'--baseline-tree: no env.sh in {args.baseline_tree}')
        plants.append((f'baseline {args.baseline_tree.name}', args.baseline_tree.resolve(), ''))
    if len(plants) < 2:
        sys.exit('nothing to compare: give --baseline-tree, or leave out --no-by-kind')
    baseline = len(plants) - 1
    state = 'autotuning' if args.autotune else 'idle'
    load = ', '.join(f'{v:.2f}' for v in os.getloadavg())
    print(
        f'{os.cpu_count()} cores, load average {load}; '
        f'{len(plants)} plants of {args.cells} {state} {ACTUATOR} cells at once, each on a domain '
        f'of its own; CPU per cell (% of a core) over {args.window:g} s, against '
        f'{plants[baseline][0]}'
    )
    per_cell: list[list[float]] = [[] for _ in plants]
    for round_ in range(args.rounds):
        order = [(round_ + k) % len(plants) for k in range(len(plants))]
        runners = {
            k: start_plant(plants[k][1], FIRST_DOMAIN + k, args.cells, plants[k][2]) for k in order
        }
        autotunes = (
            [start_autotunes(plants[k][1], FIRST_DOMAIN + k, args.cells) for k in order]
            if args.autotune
            else []
        )
        try:
            time.sleep(args.settle)
            hosts = {k: children(runner.pid) for k, runner in runners.items()}
            before = {k: plant_cpu_s(pids) for k, pids in hosts.items()}
            started = time.monotonic()
            time.sleep(args.window)
            elapsed_s = time.monotonic() - started
            after = {k: plant_cpu_s(pids) for k, pids in hosts.items()}
        finally:
            for loop in autotunes:
                os.killpg(loop.pid, signal.SIGINT)
            for runner in runners.values():
                os.killpg(runner.pid, signal.SIGINT)
            for process in [*autotunes, *runners.values()]:
                process.wait(timeout=30)
        for k in range(len(plants)):
            per_cell[k].append(100.0 * (after[k] - before[k]) / elapsed_s / args.cells)
        print(
            f'round {round_ + 1}: '
            + ', '.join(
                f'{plants[k][0]} {per_cell[k][-1]:.1f} % ({len(hosts[k])} processes)'
                for k in range(len(plants))
            ),
            flush=True,
        )
        time.sleep(2.0)
    figures = []
    for k, (label, _, _) in enumerate(plants):
        ratios = [value / base for value, base in zip(per_cell[k], per_cell[baseline])]
        median_pct, median_ratio = statistics.median(per_cell[k]), statistics.median(ratios)
        print(
            f'{label:>24}: median {median_pct:5.1f} % of a core per cell, '
            f'{median_ratio:.2f}x {plants[baseline][0]} (rounds {min(ratios):.2f}-'
            f'{max(ratios):.2f})'
        )
        figures.append(Figure(f'{label}: CPU per {state} cell, % of a core', median_pct))
        if k != baseline:
            figures.append(
                Figure(
                    f'{label}: CPU per {state} cell against {plants[baseline][0]}, x',
                    median_ratio,
                    '<= 1',
                    baseline=1.0,
                )
            )
    write_json(args.json, figures)


if __name__ == '__main__':
    main()
