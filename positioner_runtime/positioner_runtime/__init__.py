"""What every positioner node's main() shares: executor choice, a clean stop on SIGINT/SIGTERM, /diagnostics."""
