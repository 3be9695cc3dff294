"""What every positioner node's main() shares: executor choice, a clean stop on SIGINT/SIGTERM,
/diagnostics, write protection and a rate-limited log for what peers can make it refuse; and, for
the runners, tests and benchmarks that start nodes, stopping their processes."""
