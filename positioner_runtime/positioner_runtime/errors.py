"""The one error class of positioner_runtime."""

from __future__ import annotations


class StreamError(ValueError):
    """Bytes taken from a stream that are not the message its topic carries; the message says how
    they fall short."""
