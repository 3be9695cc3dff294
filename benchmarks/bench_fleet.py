"""Fleet commissioning of a mixed plant: all cells autotuned at once, total time against the
slowest.

Run 1: a plant (`positioner plant`'s hosts) of one cell per actuator, autotuned with the Fleet
behind `positioner autotune --all`, as many at once as it measures the host can hold (or
`--concurrency K`); prints the concurrency and why, the table, each T_up against Table 2 (3 % is
the goal: a cell further off must have failed, not succeeded), the total wall time and its ratio to
the slowest single autotune (its own `duration_s`). Run 2: the same plant less its last cell,
plus that cell run as `positioner cell` processes, whose simulator is killed in the middle of its
autotune (step 3): that cell must be reported failed and the others succeed.

    python benchmarks/bench_fleet.py [--actuators "NAME,NAME,..."] [--concurrency K] [--no-kill]
"""

from __future__ import annotations

import argparse
import os
import time
import uuid

import rclpy
from rclpy.executors import SingleThreadedExecutor

from bench_many_cells import SimulatorTrips, children_silenced
from figures import Figure, add_json_option, write_json
from positioner_bringup.cell import Cell, cell_nodes, plant_nodes
from positioner_bringup.fleet import CellRun, Fleet, choose_concurrency, measure_load, table
from positioner_msgs.action import Autotune
from positioner_runtime.names import AUTOTUNE
from positioner_sim.presets import preset_table

DEFAULT_ACTUATORS = (
    'AT63SR5 Air Torque',
    'F79E003M Keystone',
    '3271 Samson',
    '37-9 Masoneilan',
    'R250 Polna',
    '271 Samson',
    'R1-400 Polna',
    'AT63SR5 Air Torque',
)


#: The goal of a fleet's T_up against Table 2: a success further off is a wrong tuning.
T_UP_GOAL = 0.03


def autotune_all(
    namespaces: list[str], on_change=None, concurrency: int | None = None
) -> tuple[list[CellRun], float, str]:
    """The Fleet over ``namespaces`` once their servers are up, at most ``concurrency`` at once
    (None: as `positioner autotune` measures it); its runs, its wall time and the concurrency with
    the simulators' fail-action figures (SimulatorTrips) at its end (printed by the caller: the
    children's silencing covers this process's output too)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'bench_fleet_{uuid.uuid4().hex[:6]}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    trips = SimulatorTrips(node, namespaces)
    try:
        from rclpy.action import ActionClient

        clients = [ActionClient(node, Autotune, f'{ns}/{AUTOTUNE}') for ns in namespaces]
        deadline = time.monotonic() + 60.0
        while not all(c.server_is_ready() for c in clients) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        end = time.monotonic() + 3.0  # the controllers and samplers have their first states
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        why = '--concurrency'
        if concurrency is None:
            load = measure_load(node, lambda: executor.spin_once(timeout_sec=0.1), namespaces)
            concurrency, why = choose_concurrency(len(namespaces), load)
        started = time.monotonic()
        runs = Fleet(
            node,
            executor,
            namespaces,
            goal=Autotune.Goal(apply=True),
            concurrency=concurrency,
            on_change=on_change,
        ).run()
        wall_s = time.monotonic() - started
        end = (
            time.monotonic() + 1.5
        )  # a diagnostics period more: every simulator's figures after the autotunes
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        return runs, wall_s, f'at most {concurrency} at once ({why}); {trips.summary()}'
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def report(
    runs: list[CellRun], wall_s: float, actuators: list[str], trips: str
) -> tuple[float, int]:
    """Print the runs; return the total wall time over the slowest single autotune's, and how many
    succeeded with a T_up more than T_UP_GOAL off Table 2."""
    print(table(runs))
    print(f'concurrency, simulators: {trips}')
    table2 = {p.name: p.t_up_s for p in preset_table()}
    wrong = 0
    for run, actuator in zip(runs, actuators):
        if run.success:
            off = run.result['t_up_s'] / table2[actuator] - 1
            wrong += abs(off) > T_UP_GOAL
            print(
                f"  {run.namespace:16} {actuator:20} T_up {run.result['t_up_s']:.3f} s, Table 2 "
                f"{table2[actuator]:.2f} s ({100 * off:+.1f} %)"
                + (f' MORE THAN {100 * T_UP_GOAL:g} % OFF' if abs(off) > T_UP_GOAL else '')
            )
    slowest = max((run.result.get('duration_s', 0.0) for run in runs), default=0.0)
    print(
        f'{sum(r.success for r in runs)} of {len(runs)} succeeded; total {wall_s:.1f} s, slowest '
        'single autotune '
        f'{slowest:.1f} s: ratio {wall_s / slowest if slowest else float("nan"):.2f}; load '
        'average ' + ', '.join(f'{v:.2f}' for v in os.getloadavg()),
        flush=True,
    )
    return wall_s / slowest if slowest else float('nan'), wrong


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--actuators', default=','.join(DEFAULT_ACTUATORS), help='one cell per preset named'
    )
    parser.add_argument(
        '--concurrency', type=int, help='at most K at once (default: measured, as the command)'
    )
    parser.add_argument('--no-kill', action='store_true', help='run 1 only')
    add_json_option(parser)
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    actuators = [a.strip() for a in args.actuators.split(',') if a.strip()]
    tag = uuid.uuid4().hex[:4]
    names = [f'/fleet_{tag}_{k:02d}' for k in range(1, len(actuators) + 1)]
    cells = {
        ns: {'actuator': actuator, 'seed': k}
        for k, (ns, actuator) in enumerate(zip(names, actuators))
    }
    print(
        f'run 1: a plant of {len(names)} cells, autotuned; load average '
        + ', '.join(f'{v:.2f}' for v in os.getloadavg()),
        flush=True,
    )
    with children_silenced(), Cell(plant_nodes(cells)):
        runs, wall_s, trips = autotune_all(names, concurrency=args.concurrency)
    ratio, wrong = report(runs, wall_s, actuators, trips)
    figures = [
        Figure(
            f'fleet of {len(names)}: autotunes failed', sum(not r.success for r in runs), '== 0'
        ),
        Figure(
            f'fleet of {len(names)}: successes with T_up more than {100 * T_UP_GOAL:g} % off '
            'Table 2',
            wrong,
            '== 0',
        ),
        Figure(f'fleet of {len(names)}: total / slowest single autotune', ratio),
    ]
    if args.no_kill:
        write_json(args.json, figures)
        return
    victim = names[-1]
    print(
        f'\nrun 2: the same, {victim} ({actuators[-1]}) as processes of its own, its simulator '
        'killed at step 3',
        flush=True,
    )
    killed = []
    with (
        children_silenced(),
        Cell(plant_nodes({ns: cells[ns] for ns in names[:-1]})),
        Cell(cell_nodes(cells[victim]), namespace=victim) as alone,
    ):

        def on_change(run: CellRun) -> None:
            if run.namespace == victim and run.step >= 3 and not killed:
                alone.processes['positioner_sim/actuator_sim'].kill()
                killed.append(time.monotonic())

        runs, wall_s, trips = autotune_all(names, on_change, args.concurrency)
    print(
        f"simulator of {victim} "
        f"{'killed at step 3' if killed else 'NOT killed (its autotune never reached step 3)'}"
    )
    report(runs, wall_s, actuators, trips)
    victim_failed = int(
        bool(killed) and any(r.namespace == victim and not r.success for r in runs)
    )
    write_json(
        args.json,
        [
            *figures,
            Figure(
                'fleet, one simulator killed: that cell reported failed', victim_failed, '== 1'
            ),
            Figure(
                'fleet, one simulator killed: other autotunes failed',
                sum(not r.success for r in runs if r.namespace != victim),
                '== 0',
            ),
        ],
    )


if __name__ == '__main__':
    main()
