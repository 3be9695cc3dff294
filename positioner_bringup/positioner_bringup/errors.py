"""The errors of positioner_bringup: one base, one class per module that can fail on its input or
its nodes."""

from __future__ import annotations


class BringupError(Exception):
    """Base of every positioner_bringup error."""


class CommandError(BringupError):
    """A user-facing failure: printed as one line on stderr, exit status 2, no traceback."""


class CellError(BringupError, RuntimeError):
    """A node of the cell could not be started or died."""


class PlantError(BringupError, ValueError):
    """A plant that cannot be built: the cell and the reason named."""


class HostError(BringupError, RuntimeError):
    """A hosted node could not be built: its cell named."""


class DemoError(BringupError, RuntimeError):
    """The demo cannot run as asked; the message says why and what to do."""


class BridgeError(BringupError, ValueError):
    """``positioner foxglove`` cannot serve as asked (an address that is none, a parameter name
    that names no node); the message says why."""


class HmiError(BringupError, ValueError):
    """``positioner hmi`` cannot start or serve as asked (an address it must not bind without
    users, a history database it cannot open); the message says why."""


class UsersFileError(HmiError):
    """A users file that cannot be read or written: the path, the line and what is wrong with it,
    never what the file holds (a line of it is a password hash)."""
