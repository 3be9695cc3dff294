"""The ``positioner`` command line: parse, call a package function, print.

Each subcommand lives in ``positioner_bringup.commands.<name>`` and exposes
``register(subparsers)``, which adds its parser and sets ``run=<function(args) -> exit code>``.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from positioner_bringup.errors import CommandError

# Subcommand modules, in the order `positioner --help` lists them.
COMMANDS: tuple[str, ...] = (
    'demo',
    'cell',
    'plant',
    'autotune',
    'record',
    'bag',
    'analyze',
    'signature',
    'identify',
    'presets',
    'fit_rules',
    'calibrate',
    'step_test',
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='positioner',
        description='Simulated electro-pneumatic valve positioner cell and its heterogenic autotuner.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name in COMMANDS:
        importlib.import_module(f'positioner_bringup.commands.{name}').register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except CommandError as err:
        tool = getattr(args, 'tool', None)  # a command with tools of its own: `positioner bag repair`
        print(f'positioner {args.command}{f" {tool}" if tool else ""}: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `positioner ... | head`: the reader left; not an error of ours
        sys.stderr.close()
        return 0


if __name__ == '__main__':
    sys.exit(main())
