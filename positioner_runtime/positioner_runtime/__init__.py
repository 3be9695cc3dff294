"""What every positioner node's main() shares: executor choice, a clean stop on SIGINT/SIGTERM,
/diagnostics; and, for the runners, tests and benchmarks that start nodes, stopping their
processes."""
