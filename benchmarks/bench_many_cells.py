"""Many cells on one machine: N cells, all autotuned at once.

The cells run as `positioner plant` runs them (``--runner plant``: plant_host processes of whole
cells, one per core or ``--hosts K``, or with ``--by-kind`` one per node kind) or as N `positioner
cell --process-per-node` (``--runner cells``: three processes per cell). For each N: the worst
controller's control rate and missed cycles (from each controller's 1 Hz /diagnostics, over the
window that starts with the autotunes), how many autotunes succeeded and their T_up against Table
2, the CPU of the cells' processes (per cent of one core) idle (``--idle`` seconds before the
autotunes) and over the window, the same CPU per control cycle the controllers ran (which a busy
machine moves less than CPU per second: a starved cell runs fewer cycles), how busy the whole
machine was (everything on it, other users included; /proc/stat), and the simulators' fail-safe
trips. N = 1 is the baseline: CPU per cell relative to it shows how the cost grows. Holding 400 Hz
means: every controller at >= 396 cycles/s with < 1 % missed cycles, no fail-safe trip, and every
autotune succeeding with T_up within 3 % of Table 2.

    python benchmarks/bench_many_cells.py [--counts 1,2,4,8,12] [--runner plant|cells]
        [--hosts K | --by-kind] [--window 12] [--idle 6] [--actuator NAME] [--autogroup-nice N]

On a machine others share, Linux's autogroups give every session an equal share of the CPU
whatever its processes' nice values, and each node process of a cell is a session of its own: the
cells then get a few per cent each and measure the scheduler, not themselves. ``--autogroup-nice
-10`` (root) gives the cells' and this probe's autogroups that nice
(``/proc/PID/autogroup``), so that they get the CPU they ask for.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor

from figures import Figure, add_json_option, write_json

from positioner_bringup.cell import Cell, cell_nodes, plant_nodes
from positioner_msgs.action import Autotune
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import AUTOTUNE, CONTROLLER_NODE, DIAGNOSTICS_TOPIC, SIM_NODE
from positioner_sim.presets import preset_table

RATE_HZ = 400.0
HELD_RATE_HZ = 0.99 * RATE_HZ
HELD_MISSED_PCT = 1.0
HELD_T_UP_REL = 0.03  # every autotune's T_up within 3 % of Table 2
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of one process."""
    fields = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def set_autogroup_nice(pids: list[int], nice: int) -> None:
    """The autogroup nice of each process's session (Linux, root to lower it); refused: said once,
    the run goes on."""
    for pid in pids:
        try:
            Path(f'/proc/{pid}/autogroup').write_text(str(nice))
        except OSError as err:
            print(f'--autogroup-nice: process {pid}: {err}', file=sys.stderr)
            return


def machine_ticks() -> tuple[int, int]:
    """(busy, total) jiffies of all cores since boot."""
    values = [int(v) for v in open('/proc/stat').readline().split()[1:]]
    idle = values[3] + values[4]  # idle + iowait
    return sum(values) - idle, sum(values)


@contextlib.contextmanager
def children_silenced():
    """Processes started inside inherit /dev/null as stdout and stderr (3N nodes logging would bury
    the table)."""
    sys.stdout.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


class SimulatorTrips:
    """The fail-action figures every simulator under ``namespaces`` reports on /diagnostics (its
    newest status each): fail-safe trips and lease lapses since it started, and its worst drive age
    per second."""

    def __init__(self, node, namespaces: list[str]) -> None:
        self.names = {f"/{ns.strip('/')}/{SIM_NODE}: actuator" for ns in namespaces}
        self.newest: dict[str, dict[str, str]] = {}
        self.worst_age_s = 0.0
        node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 100)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name in self.names:
                values = self.newest[status.name] = values_of(status)
                self.worst_age_s = max(self.worst_age_s, float(values['drive_age_max_s']))

    def count(self) -> int:
        """Fail-safe trips of all the simulators since they started."""
        return sum(int(v['fail_safe_trips']) for v in self.newest.values())

    def summary(self) -> str:
        trips = self.count()
        lapses = sum(int(v['lease_lapses']) for v in self.newest.values())
        return (
            f'fail-safe trips {trips}, lease lapses {lapses}, worst drive age '
            f'{self.worst_age_s:.3f} s '
            f'(timeout {next(iter(self.newest.values()), {}).get("drive_timeout_s", "?")} s) over '
            f'{len(self.newest)} of {len(self.names)} simulators'
        )


class Probe:
    """One node that sends the autotune goals and gathers every controller's diagnostics.

    It spins in the caller's thread only (``spin_until``): rclpy 7.1's ActionClient files a goal
    after sending it, so an executor spinning in another thread can take the answer first and drop
    it.
    """

    def __init__(self, namespaces: list[str]) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f'many_cells_{uuid.uuid4().hex[:6]}', context=self.context)
        self.recording = False
        self.windows: dict[str, list[dict[str, str]]] = {
            f'/{ns}/{CONTROLLER_NODE}': [] for ns in namespaces
        }
        self.idle_cycles = 0  # the controllers' cycles while ``counting_idle``
        self.counting_idle = False
        self.node.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 100
        )
        self.actions = {
            ns: ActionClient(self.node, Autotune, f'/{ns}/{AUTOTUNE}') for ns in namespaces
        }
        self.trips = SimulatorTrips(self.node, namespaces)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.hardware_id in self.windows and status.name.endswith(': control loop'):
                if self.recording:
                    self.windows[status.hardware_id].append(values_of(status))
                elif self.counting_idle:
                    self.idle_cycles += int(values_of(status)['cycles'])

    def spin_until(self, predicate, timeout_s: float) -> bool:
        """Spin until ``predicate()`` or ``timeout_s``; its last value."""
        deadline = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return bool(predicate())

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def measure(
    count: int,
    actuator: str,
    window_s: float,
    runner: str,
    hosts: int | None,
    by_kind: bool,
    idle_s: float,
    autogroup_nice: int | None = None,
) -> dict[str, float]:
    tag = uuid.uuid4().hex[:4]
    namespaces = [f'valve_{tag}_{k:02d}' for k in range(1, count + 1)]
    probe = Probe(namespaces)
    if runner == 'plant':
        plant = {ns: {'actuator': actuator} for ns in namespaces}
        cells = [Cell(plant_nodes(plant, hosts=hosts, by_kind=by_kind))]
    else:
        cells = [Cell(cell_nodes({'actuator': actuator}), namespace=ns) for ns in namespaces]
    try:
        with children_silenced():
            for cell in cells:
                cell.__enter__()
        if autogroup_nice is not None:
            set_autogroup_nice(
                [os.getpid(), *(p.pid for cell in cells for p in cell.processes.values())],
                autogroup_nice,
            )
        if not probe.spin_until(
            lambda: all(a.server_is_ready() for a in probe.actions.values()), 60.0
        ):
            raise RuntimeError(f'{count} cells did not come up within 60 s')
        probe.spin_until(
            lambda: False, 3.0
        )  # every controller has its first actuator/state and diagnostics
        pids = [p.pid for cell in cells for p in cell.processes.values()]
        idle0, idle_wall0 = sum(cpu_seconds(p) for p in pids), time.monotonic()
        probe.counting_idle = True
        probe.spin_until(lambda: False, idle_s)
        probe.counting_idle = False
        idle_wall_s = time.monotonic() - idle_wall0
        idle_cpu_s = sum(cpu_seconds(p) for p in pids) - idle0
        cpu0, probe0 = sum(cpu_seconds(p) for p in pids), cpu_seconds(os.getpid())
        (busy0, total0), wall0 = machine_ticks(), time.monotonic()
        probe.recording = True
        sent = [
            action.send_goal_async(Autotune.Goal(apply=True)) for action in probe.actions.values()
        ]
        if not probe.spin_until(lambda: all(f.done() for f in sent), 30.0):
            raise RuntimeError('the autotune goals were not accepted')
        results = [f.result().get_result_async() for f in sent]
        probe.spin_until(lambda: all(r.done() for r in results), 120.0)
        autotune_s = time.monotonic() - wall0
        probe.spin_until(lambda: False, max(0.0, window_s - autotune_s))
        probe.recording = False
        elapsed_s = time.monotonic() - wall0
        cpu_s = sum(cpu_seconds(p) for p in pids) - cpu0
        cpu_pct = 100.0 * cpu_s / elapsed_s
        probe_pct = 100.0 * (cpu_seconds(os.getpid()) - probe0) / elapsed_s
        busy1, total1 = machine_ticks()
        machine_pct = 100.0 * (busy1 - busy0) / max(1, total1 - total0)  # of all cores
        others_pct = max(0.0, machine_pct * os.cpu_count() - cpu_pct - probe_pct)  # of one core
        dead = [name for cell in cells for name, _ in cell.dead()]
        trips, trip_count = probe.trips.summary(), probe.trips.count()
    finally:
        for cell in cells:
            cell.stop()
        probe.close()
    outcomes = [r.result().result for r in results if r.done()]
    t_up = [o.t_up_s for o in outcomes if o.success]
    table2_t_up_s = next(p.t_up_s for p in preset_table() if p.name == actuator)
    t_up_err = [abs(t / table2_t_up_s - 1.0) for t in t_up]
    rates, missed, all_cycles = [], [], 0
    for windows in probe.windows.values():
        all_cycles += sum(int(w['cycles']) for w in windows)
        full = windows[1:-1] or windows  # the first and last windows straddle the recording's ends
        cycles = sum(int(w['cycles']) for w in full)
        lost = sum(int(w['missed_cycles']) for w in full)
        rates.append(cycles / len(full) if full else 0.0)  # one diagnostics window per second
        missed.append(100.0 * lost / max(1, cycles + lost))
    return {
        'cells': count,
        'autotuned': len(t_up),
        'autotune_s': autotune_s,
        't_up_min_s': min(t_up, default=float('nan')),
        't_up_max_s': max(t_up, default=float('nan')),
        't_up_err_max_pct': 100.0 * max(t_up_err, default=float('nan')),
        't_up_held': len(t_up) == count and max(t_up_err) <= HELD_T_UP_REL,
        'rate_min_hz': min(rates),
        'missed_max_pct': max(missed),
        'missed_mean_pct': float(np.mean(missed)),
        'cpu_pct': cpu_pct,
        'cpu_per_cell_pct': cpu_pct / count,
        'idle_per_cell_pct': 100.0 * idle_cpu_s / idle_wall_s / count,
        # both windows' CPU over the cycles the controllers reported in them (the recorded
        # diagnostics cover about the window; the idle count its own seconds)
        'cpu_per_cycle_us': 1e6 * cpu_s / max(1, all_cycles),
        'idle_per_cycle_us': 1e6 * idle_cpu_s / max(1, probe.idle_cycles),
        'machine_busy_pct': machine_pct,
        'others_pct': others_pct,
        'dead': len(dead),
        'trips': trips,
        'trip_count': trip_count,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--counts', default='1,2,4,8,12', help='numbers of cells to try, in order')
    parser.add_argument(
        '--runner',
        choices=('plant', 'cells'),
        default='plant',
        help="plant: positioner plant's hosts (below); cells: three processes per cell "
        '(positioner cell --process-per-node)',
    )
    layout = parser.add_mutually_exclusive_group()
    layout.add_argument(
        '--hosts',
        type=int,
        default=None,
        metavar='K',
        help='with --runner plant: K processes of whole cells (default: one per core)',
    )
    layout.add_argument(
        '--by-kind',
        action='store_true',
        help='with --runner plant: one process per node kind (positioner plant --by-kind)',
    )
    parser.add_argument(
        '--window', type=float, default=12.0, help='seconds measured from the autotune requests'
    )
    parser.add_argument(
        '--idle',
        type=float,
        default=6.0,
        help='seconds of idle cells measured before the autotune requests',
    )
    parser.add_argument(
        '--actuator', default='AT63SR5 Air Torque', help='Table 1 preset of every cell'
    )
    parser.add_argument(
        '--autogroup-nice',
        type=int,
        default=None,
        metavar='N',
        help="the nice of the cells' and this probe's autogroups (a shared machine; see above)",
    )
    add_json_option(parser)
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    load = ', '.join(f'{v:.2f}' for v in os.getloadavg())
    if args.runner != 'plant':
        hosted = ''
    elif args.by_kind:
        hosted = ' by node kind'
    else:
        hosted = f' in {args.hosts or "one per core"} hosts of whole cells'
    print(
        f'{os.cpu_count()} cores, load average {load}; runner {args.runner}{hosted}; every cell: '
        'actuator_sim, '
        f'positioner_controller, positioner_autotune ({args.actuator}, Table 2 T_up '
        f'{next(p.t_up_s for p in preset_table() if p.name == args.actuator):g} s), all '
        'autotuned at once; '
        f'idle {args.idle:g} s, then window {args.window:g} s'
        + (f'; autogroup nice {args.autogroup_nice}' if args.autogroup_nice is not None else '')
    )
    header = (
        f"{'cells':>5} {'tuned':>5} {'tune s':>6} {'T_up s':>13} {'err %':>5} {'min Hz':>7} "
        f"{'missed %':>13} {'idle %':>6} {'CPU %':>6} {'per cell':>8} {'x N=1':>5} "
        f"{'us/cyc':>11} {'machine %':>9} {'others %':>8} {'trips':>5}  held"
    )
    print(header)
    baseline = None
    held, figures = [], []
    for count in (int(c) for c in args.counts.split(',')):
        r = measure(
            count,
            args.actuator,
            args.window,
            args.runner,
            args.hosts,
            args.by_kind,
            args.idle,
            args.autogroup_nice,
        )
        baseline = baseline or r['cpu_per_cell_pct']
        ok = (
            r['rate_min_hz'] >= HELD_RATE_HZ
            and r['missed_max_pct'] < HELD_MISSED_PCT
            and r['dead'] == 0
            and r['trip_count'] == 0
            and r['t_up_held']
        )
        held.append((count, ok))
        figures += [
            Figure(
                f'{count} cells: worst control rate, Hz', r['rate_min_hz'], f'>= {HELD_RATE_HZ:g}'
            ),
            Figure(
                f'{count} cells: worst missed cycles, %',
                r['missed_max_pct'],
                f'< {HELD_MISSED_PCT:g}',
            ),
            Figure(f'{count} cells: autotunes failed', count - r['autotuned'], '== 0'),
            Figure(
                f'{count} cells: worst |T_up / Table 2 - 1|, %',
                r['t_up_err_max_pct'],
                f'<= {100 * HELD_T_UP_REL:g}',
            ),
            Figure(
                f'{count} cells: CPU per cell, % of a core (baseline: the first N)',
                r['cpu_per_cell_pct'],
                baseline=baseline if len(held) > 1 else None,
            ),
            Figure(f'{count} cells: CPU per cell idle, % of a core', r['idle_per_cell_pct']),
            Figure(f'{count} cells: CPU per control cycle, us', r['cpu_per_cycle_us']),
            Figure(f'{count} cells: machine busy, % of all cores', r['machine_busy_pct']),
            Figure(f'{count} cells: fail-safe trips', r['trip_count'], '== 0'),
        ]
        print(
            f"{r['cells']:5d} {r['autotuned']:5d} {r['autotune_s']:6.1f} "
            f"{r['t_up_min_s']:6.3f}-{r['t_up_max_s']:6.3f} {r['t_up_err_max_pct']:5.1f} "
            f"{r['rate_min_hz']:7.1f} "
            f"{r['missed_mean_pct']:6.2f}/{r['missed_max_pct']:6.2f} "
            f"{r['idle_per_cell_pct']:6.1f} {r['cpu_pct']:6.0f} "
            f"{r['cpu_per_cell_pct']:8.1f} {r['cpu_per_cell_pct'] / baseline:5.2f} "
            f"{r['idle_per_cycle_us']:5.0f}/{r['cpu_per_cycle_us']:5.0f} "
            f"{r['machine_busy_pct']:9.0f} "
            f"{r['others_pct']:8.0f} {r['trip_count']:5d}  "
            f"{'yes' if ok else 'no'}",
            flush=True,
        )
        print(f"      simulators: {r['trips']}", flush=True)
    largest = max((count for count, ok in held if ok), default=0)
    print(
        f'largest N holding {RATE_HZ:g} Hz with < {HELD_MISSED_PCT:g} % missed cycles, every '
        'T_up within '
        f'{100 * HELD_T_UP_REL:g} % of Table 2: {largest or "none"}; load average now '
        + ', '.join(f'{v:.2f}' for v in os.getloadavg())
    )
    print(
        'err %: worst |T_up / Table 2 - 1|. missed %: mean/worst controller. idle %: the cells\' '
        'CPU per cell before the autotunes; CPU %, per cell: of one core, the cells\' processes '
        'over the window. us/cyc: the cells\' CPU per control cycle run, idle/window. machine %: '
        'of all cores, everything on the machine; others %: of one core, what is neither the '
        'cells nor this probe (other users of a shared machine). trips: fail-safe trips of the '
        'simulators.'
    )
    write_json(args.json, figures)


if __name__ == '__main__':
    main()
