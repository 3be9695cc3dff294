"""``positioner plant``: many cells on this host, in one process per node kind (or K of whole
cells), until Ctrl-C."""

from __future__ import annotations

import argparse
from pathlib import Path

from positioner_bringup.cell import Cell, plant_nodes
from positioner_bringup.errors import CommandError
from positioner_bringup.commands.cell import (
    add_foxglove_option,
    add_write_protect_option,
    foxglove_nodes,
    run_until_stopped,
)
from positioner_bringup.commands.record import add_storage_option
from positioner_bringup.errors import PlantError
from positioner_bringup.plant import cells_from_count, cells_from_file
from positioner_bringup.plant_host import KINDS as NODE_KINDS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'plant',
        help='run many simulated cells (valve_01..) until Ctrl-C',
        description='Start N cells, each its own namespace with the nodes, topics, services and '
        'parameters of `positioner cell`, hosted in processes of whole cells (one per core, or '
        '--hosts K), or in one process per node kind (simulators, controllers, autotunes) with '
        '--by-kind.',
    )
    parser.add_argument(
        '--cells', type=int, default=None, metavar='N', help='number of cells valve_01..valve_N'
    )
    parser.add_argument(
        '--actuators',
        metavar='"NAME,NAME,..."',
        help='Table 1 presets cycled over the cells (default: R1-400 Polna for all)',
    )
    parser.add_argument(
        '--file',
        type=Path,
        metavar='PLANT.yaml',
        help='a plant file: namespace -> preset, or geometry, and seed (instead of --cells)',
    )
    parser.add_argument(
        '--hosts',
        type=int,
        default=None,
        metavar='K',
        help='K processes, each hosting whole cells (the cells dealt out in turn), so that every '
        "cell's 400 Hz state and drive stay within one process (default: one per core, at most "
        'one per cell)',
    )
    parser.add_argument(
        '--by-kind',
        action='store_true',
        help='one process per node kind instead, each hosting that node of every cell (the '
        'layout of --only)',
    )
    parser.add_argument(
        '--only',
        metavar='KIND[,KIND]',
        help=f"run only these node kinds ({', '.join(NODE_KINDS)}): this machine's share of a "
        "plant "
        'whose other nodes run on other machines',
    )
    parser.add_argument(
        '--record',
        metavar='BAG',
        help="also record every cell's topics into this rosbag2 bag directory",
    )
    add_storage_option(parser)
    add_write_protect_option(parser)
    add_foxglove_option(parser, "every cell (the domain's topics)", '`positioner foxglove`')
    parser.set_defaults(run=run)


def node_kinds(text: str | None) -> tuple[str, ...] | None:
    """The node kinds of --only (comma-separated), None for all; CommandError for another name."""
    if text is None:
        return None
    kinds = tuple(kind.strip() for kind in text.split(',') if kind.strip())
    if not kinds or any(kind not in NODE_KINDS for kind in kinds):
        raise CommandError(f"--only: node kinds are {', '.join(NODE_KINDS)}; got {text!r}")
    return kinds


def plant_cells(args: argparse.Namespace) -> dict[str, dict[str, object]]:
    """The cells the options describe, checked (CommandError before anything starts)."""
    if (args.file is None) == (args.cells is None):
        raise CommandError('give either --cells N or --file PLANT.yaml')
    if args.file is not None and args.actuators:
        raise CommandError(
            '--actuators goes with --cells; a plant file names each cell\'s actuator'
        )
    try:
        if args.file is not None:
            return cells_from_file(args.file)
        actuators = [name.strip() for name in (args.actuators or '').split(',') if name.strip()]
        return cells_from_count(args.cells, actuators)
    except PlantError as err:
        raise CommandError(str(err)) from err


def run(args: argparse.Namespace) -> int:
    cells = plant_cells(args)
    kinds = node_kinds(args.only)
    if args.hosts is not None and args.hosts < 1:
        raise CommandError(f'--hosts must be at least 1, got {args.hosts}')
    if args.by_kind and args.hosts is not None:
        raise CommandError('--by-kind and --hosts are two layouts: give one')
    return run_until_stopped(
        lambda: Cell(
            plant_nodes(
                cells,
                hosts=args.hosts,
                by_kind=args.by_kind,
                record=args.record,
                storage=args.storage,
                kinds=kinds,
                write_protect=args.write_protect,
            )
            + foxglove_nodes(args.foxglove, '')
        ),
        lambda plant: (
            f'plant of {len(cells)} cells running: {", ".join(cells)}; processes: '
            f'{", ".join(plant.processes)} (Ctrl-C stops)'
        ),
    )
