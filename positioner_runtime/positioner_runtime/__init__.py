"""What every positioner node's main() shares: executor choice, a clean stop on SIGINT/SIGTERM,
/diagnostics, write protection and a rate-limited log for what peers can make it refuse; for
the runners, tests and benchmarks that start nodes, stopping their processes; and for every reader
and writer of a path given from outside, ``files``."""
