"""The errors of positioner_bags: one class, as every failure names its path, topic or type."""

from __future__ import annotations

__all__ = ['BagError']


class BagError(Exception):
    """A bag cannot be written, read or repaired as asked; the message names the path, topic or
    type."""
