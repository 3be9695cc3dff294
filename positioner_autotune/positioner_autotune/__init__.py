"""Heterogenic autotuner: Algorithm 1 identification of T_up/T_down, rules R1-R8, and the
positioner_autotune node."""
