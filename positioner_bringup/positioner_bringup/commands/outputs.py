"""The output paths of the commands: ``--force``, and the checks every command makes before its
work (a calibration that takes minutes must not end refusing its output).

A command writes only new files and files positioner wrote itself, never one of its inputs
(positioner_runtime.files); ``--force`` lets it replace a file that is not positioner's, never an
input. A refusal is one line and exit status 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from pathlib import Path

from positioner_bringup.errors import CommandError
from positioner_runtime.errors import FileError, NotOursError
from positioner_runtime.files import check_output


def add_force_option(parser: argparse.ArgumentParser) -> None:
    """``--force``, for every command that writes files."""
    parser.add_argument(
        '--force',
        action='store_true',
        help='replace output files that positioner did not write, or that were edited since '
        '(never an input of the command)',
    )


def command_error(err: FileError) -> CommandError:
    """The one line of a refused output; for a file that is not positioner's, how to force it."""
    if isinstance(err, NotOursError):
        return CommandError(f'{err}: not overwritten (--force replaces it)')
    return CommandError(str(err))


def check_outputs(
    paths: Iterable[str | Path], kind: str, *, force: bool, inputs: Iterable[str | Path] = ()
) -> None:
    """CommandError unless every one of ``paths`` may be written as ``kind``."""
    inputs = tuple(inputs)
    for path in paths:
        try:
            check_output(path, kind, force=force, inputs=inputs)
        except FileError as err:
            raise command_error(err) from None
