"""The errors of positioner_bringup: one base, one class per module that can fail on its input or its nodes."""
from __future__ import annotations


class BringupError(Exception):
    """Base of every positioner_bringup error."""
