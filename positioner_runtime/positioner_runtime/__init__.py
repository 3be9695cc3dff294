"""What every positioner node's main() shares: executor choice and a clean stop on SIGINT/SIGTERM."""
