"""``positioner fit-rules``: an expert table in, the fit quality table out, a rules YAML
written."""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import pytest

from positioner_autotune.rules import default_rules, load_rules
from positioner_bringup.cli import main

# Rules with known values (the paper-anchored ones), to make an expert table from.
PAPER_RULES = load_rules(
    Path(__file__).parents[1] / 'positioner_autotune' / 'data' / 'paper_anchored_rules.yaml'
)

TABLE_2 = [
    ('AT63SR5', 0.11, 0.25),
    ('3271', 0.14, 0.69),
    ('37-9', 0.93, 2.07),
    ('R250', 0.68, 2.40),
    ('R1-400', 2.40, 5.13),
    ('38-13', 5.79, 9.95),
    ('R1000', 7.88, 23.98),
]


@pytest.fixture
def expert_csv(tmp_path):
    """Actuators tuned exactly by the default rules on T_down, with 10 % scatter on kp."""
    lines = ['actuator,t_up_s,t_down_s,kp,ti_s,td_s,tr_s']
    for k, (name, t_up_s, t_down_s) in enumerate(TABLE_2):
        settings = dataclasses.asdict(PAPER_RULES.settings(t_up_s, t_down_s, 'down'))
        settings['kp'] *= 1.1 if k % 2 else 0.9
        lines.append(
            ','.join(
                [name, str(t_up_s), str(t_down_s)] + [repr(value) for value in settings.values()]
            )
        )
    path = tmp_path / 'expert.csv'
    path.write_text('\n'.join(lines) + '\n')
    return path


def test_fit_rules_prints_the_quality_of_every_rule_and_writes_the_rules(
    expert_csv, tmp_path, capsys
):
    output = tmp_path / 'rules.yaml'
    assert main(['fit-rules', str(expert_csv), '-o', str(output), '--model', 'paper']) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"7 actuators from {expert_csv}, model 'paper'"
    assert lines[1].split() == ['rule', 'basis', 'setting', 'law', 'n', 'r2', 'rms', 'rel', 'err']
    table = {line.split()[0]: line.split() for line in lines[2:10]}
    assert list(table) == [f'R{k}' for k in range(1, 9)]
    assert table['R1'][1:4] == ['up', 'kp', 'power'] and table['R7'][3] == 'exponential'
    assert table['R4'][4:] == ['7', '1.0000', '0.00%']  # Ti was tuned exactly on T_down
    assert float(table['R2'][6].rstrip('%')) == pytest.approx(10.0, abs=1.0)  # the kp scatter
    assert lines[10] == f'wrote {output}'
    rules = load_rules(output)
    # A least-squares refit of exact data: its coefficients agree to the last few bits, which
    # differ
    # between CPUs and BLAS kernels; 1e-9 is far below any difference a rule's setting could show.
    refitted, anchored = rules.down['ti_s'], PAPER_RULES.down['ti_s']
    assert refitted.kind == anchored.kind
    assert (refitted.a, refitted.b) == pytest.approx((anchored.a, anchored.b), rel=1e-9)
    assert 'expert.csv' in rules.provenance


def test_fit_rules_by_default_refits_the_shipped_table_to_the_shipped_rules(tmp_path, capsys):
    """One default model for fit-rules, calibrate and the shipped rules, and the limits calibrate
    gives."""
    shipped, output = default_rules(), tmp_path / 'rules.yaml'
    with resources.as_file(
        resources.files('positioner_autotune') / 'data' / 'expert_default.csv'
    ) as table:
        assert main(['fit-rules', str(table), '-o', str(output)]) == 0
    rules = load_rules(output)
    assert (rules.model, rules.limits) == (shipped.model, shipped.limits)
    for basis in ('up', 'down'):
        for setting, law in getattr(shipped, basis).items():
            refitted = getattr(rules, basis)[setting]
            assert (refitted.a, refitted.b) == pytest.approx((law.a, law.b), rel=1e-4), (
                basis,
                setting,
            )


def test_fit_rules_without_output_only_prints(expert_csv, tmp_path, capsys):
    assert main(['fit-rules', str(expert_csv), '--model', 'power']) == 0
    out = capsys.readouterr().out
    assert "model 'power'" in out and 'wrote' not in out
    assert list(tmp_path.iterdir()) == [expert_csv]


def test_fit_rules_reports_a_bad_table_as_one_line_error(tmp_path, capsys):
    bad = tmp_path / 'bad.csv'
    bad.write_text('actuator,t_up_s,t_down_s,kp,ti_s,td_s,tr_s\nR250,0.68,2.40,fast,6,0.01,7\n')
    assert main(['fit-rules', str(bad), '-o', str(tmp_path / 'rules.yaml')]) == 2
    err = capsys.readouterr().err
    assert err == f'positioner fit-rules: expert table {bad} line 2: kp is not a number\n'
    assert not (tmp_path / 'rules.yaml').exists()


def test_fit_rules_reports_an_unwritable_output(expert_csv, tmp_path, capsys):
    output = tmp_path / 'no' / 'rules.yaml'
    assert main(['fit-rules', str(expert_csv), '-o', str(output)]) == 2
    assert capsys.readouterr().err == (
        f'positioner fit-rules: {output}: no such folder {output.parent}\n'
    )
