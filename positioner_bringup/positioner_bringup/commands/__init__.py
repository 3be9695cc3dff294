"""Subcommands of the positioner command line, one module each."""

from __future__ import annotations

from positioner_bringup.errors import CommandError

#: The TCP ports the servers (``hmi``, ``foxglove``) take; 0: any free one.
TCP_PORT_RANGE = (0, 65535)


def check_port(port: int) -> None:
    """CommandError for a ``--port`` outside TCP_PORT_RANGE."""
    low, high = TCP_PORT_RANGE
    if not low <= port <= high:
        raise CommandError(f'--port must be in [{low}, {high}], got {port}')
