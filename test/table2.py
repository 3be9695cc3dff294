"""How near the paper's Table 2 a live cell's autotune must identify T_up (pytest.ini puts this
folder on sys.path): the one tolerance of the tests that autotune a running cell."""

from __future__ import annotations

import pytest

from positioner_sim.presets import preset_table

#: actuator -> T_up of Table 2, s.
TABLE2_T_UP_S = {p.name: p.t_up_s for p in preset_table()}


def table2_t_up(actuator: str):
    """Table 2's T_up of ``actuator`` within 3 % (the benchmark's goal), but at least 15 ms: on a
    loaded machine the state stream reaches the autotune late and in bursts, and 3 % of the
    fastest T_up is 1.3 samples."""
    t_up_s = TABLE2_T_UP_S[actuator]
    return pytest.approx(t_up_s, abs=max(0.03 * t_up_s, 0.015))
