"""The errors of positioner_runtime."""

from __future__ import annotations


class StreamError(ValueError):
    """Bytes taken from a stream that are not the message its topic carries; the message says how
    they fall short."""


class FileError(ValueError):
    """A path refused, or a file that cannot be read or written as asked; the message names the
    path and what is wrong with it, never what the file holds."""


class NotOursError(FileError):
    """An output path holds something positioner did not write (or that was edited since): the
    caller may let its user force the write (the command line's ``--force``)."""
