"""The errors of positioner_lab: one base, one class per module that can fail on its input."""
from __future__ import annotations


class LabError(Exception):
    """Base of every positioner_lab error."""
