"""Offline laboratory: closed-loop simulation in virtual time, the simulated expert, step tests, bag analysis and plots."""
