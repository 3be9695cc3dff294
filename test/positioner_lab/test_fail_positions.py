"""docs/safety.md's fail-position table is the one the presets give
(positioner_lab.fail_positions)."""

from __future__ import annotations

from pathlib import Path

import pytest

from positioner_lab.fail_positions import fail_position, markdown_table

DOC = Path(__file__).resolve().parents[2] / 'docs' / 'safety.md'


def test_the_documented_fail_positions_are_the_generated_ones():
    assert markdown_table() in DOC.read_text(encoding='utf-8'), (
        'run python tools/fail_positions.py --write'
    )


@pytest.mark.parametrize(
    ('actuator', 'valve'), [('R250 Polna', 'reverse'), ('AT63SR5 Air Torque', 'normal')]
)
def test_the_fail_action_rests_the_stem_at_x1_cv_0_direct_and_100_reverse(actuator, valve):
    f = fail_position(actuator)
    assert f.action == valve
    assert abs(f.fail_mm - f.x1_mm) < 0.01 * abs(f.x2_mm - f.x1_mm)
    assert f.cv_pct('direct') == pytest.approx(0.0, abs=1.0) and f.cv_pct(
        'reverse'
    ) == pytest.approx(100.0, abs=1.0)
