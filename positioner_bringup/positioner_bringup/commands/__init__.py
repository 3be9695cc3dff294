"""Subcommands of the positioner command line, one module each."""
