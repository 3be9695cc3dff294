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

# Subcommand modules, in the order `positioner --help` lists them; each command is named as its
# module, with '-' for '_'.
COMMANDS: tuple[str, ...] = (
    'demo',
    'cell',
    'plant',
    'autotune',
    'record',
    'bag',
    'foxglove',
    'hmi',
    'analyze',
    'signature',
    'identify',
    'presets',
    'fit_rules',
    'calibrate',
    'step_test',
)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or of ``only`` that one: each command module imports what
    its command runs on (the lab's plots, rclpy, ...), a second or more of start-up for all of
    them, which a command should not pay for the others."""
    parser = argparse.ArgumentParser(
        prog='positioner',
        description='Simulated electro-pneumatic valve positioner cell and its heterogenic '
        'autotuner.',
    )
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name in COMMANDS:
        if only is None or name == only:
            importlib.import_module(f'positioner_bringup.commands.{name}').register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # A command named first needs only its own parser; anything else (--help, a typo) gets all.
    modules = {module.replace('_', '-'): module for module in COMMANDS}
    named = modules.get(argv[0]) if argv else None
    args = build_parser(named).parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except CommandError as err:
        tool = getattr(
            args, 'tool', None
        )  # a command with tools of its own: `positioner bag repair`
        print(f'positioner {args.command}{f" {tool}" if tool else ""}: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `positioner ... | head`: the reader left; not an error of ours
        sys.stderr.close()
        return 0


if __name__ == '__main__':
    sys.exit(main())
