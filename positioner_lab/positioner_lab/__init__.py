"""Offline laboratory: the cores of simulator, controller and autotune together in virtual time."""
