"""Rules R1-R8: the packaged defaults, the YAML files, the fit to an expert table."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from positioner_autotune.rules import (
    BASES,
    RULE_NAMES,
    SETTINGS,
    ExpertRow,
    Law,
    Rules,
    RulesError,
    TunedSettings,
    default_rules,
    dump_rules,
    fit_rules,
    load_rules,
    read_expert_csv,
)

FIG_20 = TunedSettings(
    kp=9.6, ti_s=61.0, td_s=0.07, tr_s=15.2
)  # R1-400 Polna, T_up 2.40 s, T_down 5.13 s
TABLE_2 = [
    ('AT63SR5', 0.11, 0.25),
    ('F79E003M', 0.24, 0.28),
    ('3271', 0.14, 0.69),
    ('37-9', 0.93, 2.07),
    ('R250', 0.68, 2.40),
    ('271', 0.93, 2.23),
    ('R1-400', 2.40, 5.13),
    ('38-13', 5.79, 9.95),
    ('37-13', 5.70, 16.51),
    ('R1000', 7.88, 23.98),
]
EXPERT_HEADER = 'actuator,t_up_s,t_down_s,kp,ti_s,td_s,tr_s'
# The paper-anchored rules (R1-R8 shapes through the published R1-400 setting, Fig. 20) that the
# package shipped before the simulated expert's: rules with known values, for testing the
# machinery.
PAPER_RULES = load_rules(Path(__file__).with_name('data') / 'paper_anchored_rules.yaml')


def fit(rows, **options):
    """fit_rules within the paper-anchored rules' limits (these tests are about the laws, not the
    limits)."""
    return fit_rules(rows, limits=PAPER_RULES.limits, **options)


def expert_rows(rules: Rules, basis: str, scatter: float = 0.0, seed: int = 0) -> list[ExpertRow]:
    """Table 2 actuators 'tuned' by ``rules`` on ``basis``, each setting scattered by a log-normal
    factor."""
    rng = np.random.default_rng(seed)
    rows = []
    for name, t_up_s, t_down_s in TABLE_2:
        settings = dataclasses.asdict(rules.settings(t_up_s, t_down_s, basis))
        scattered = {
            key: value * math.exp(scatter * rng.standard_normal())
            for key, value in settings.items()
        }
        rows.append(ExpertRow(name, t_up_s, t_down_s, **scattered))
    return rows


def write_default_yaml(tmp_path, **changes) -> str:
    """The packaged rules as a YAML file, with top-level or dotted keys replaced (None deletes)."""
    path = tmp_path / 'rules.yaml'
    dump_rules(PAPER_RULES, path)
    data = yaml.safe_load(path.read_text())
    for dotted, value in changes.items():
        *parents, key = dotted.split('__')
        node = data
        for parent in parents:
            node = node[parent]
        if value is None:
            del node[key]
        else:
            node[key] = value
    path.write_text(yaml.safe_dump(data))
    return path


# --- the packaged rules
# ---------------------------------------------------------------------------
@pytest.mark.parametrize('basis', BASES)
def test_paper_anchored_rules_reproduce_the_published_r1_400_setting_on_every_basis(basis):
    settings = PAPER_RULES.settings(2.40, 5.13, basis)
    np.testing.assert_allclose(
        dataclasses.astuple(settings), dataclasses.astuple(FIG_20), rtol=1e-9
    )


def test_paper_anchored_rules_say_they_are_provisional_and_clamp_to_the_controller_ranges():
    rules = PAPER_RULES
    assert rules.model == 'paper'
    assert 'PROVISIONAL' in rules.provenance and 'Fig. 20' in rules.provenance
    assert rules.limits == {
        'kp': (0.01, 100.0),
        'ti_s': (0.01, 10000.0),
        'td_s': (0.0, 10.0),
        'tr_s': (0.0, 600.0),
    }


def test_paper_anchored_rules_have_the_paper_shapes():
    rules = PAPER_RULES
    t_s = np.array([0.2, 1.0, 5.0])
    # R1: log kp linear in log T_up (constant slope b); R7: log Tr linear in T_up.
    log_kp = np.log([rules.up['kp'](t) for t in t_s])
    np.testing.assert_allclose(
        np.diff(log_kp) / np.diff(np.log(t_s)), rules.up['kp'].b, rtol=1e-12
    )
    log_tr = np.log([rules.up['tr_s'](t) for t in t_s])
    np.testing.assert_allclose(np.diff(log_tr) / np.diff(t_s), rules.up['tr_s'].b, rtol=1e-12)
    for basis, setting in [('up', 'ti_s'), ('up', 'td_s')] + [('down', s) for s in SETTINGS]:
        law = getattr(rules, basis)[setting]
        np.testing.assert_allclose([law(t) / t for t in t_s], law.a, rtol=1e-12)


def test_default_rules_on_up_and_down_agree_as_far_as_table_2_allows():
    # Proportional rules on the two bases differ by gamma / 2.14 (the anchor's T_down / T_up), and
    # Table 2's gamma spans 1.17 .. 4.93: a factor 2.5 either way is all the data permit.
    rules = PAPER_RULES
    for _, t_up_s, t_down_s in TABLE_2:
        up, down = rules.settings(t_up_s, None, 'up'), rules.settings(None, t_down_s, 'down')
        for setting in ('kp', 'ti_s', 'td_s'):
            assert 1 / 2.5 < getattr(up, setting) / getattr(down, setting) < 2.5


# --- settings
# -------------------------------------------------------------------------------------
def test_both_is_the_geometric_mean_of_up_and_down():
    rules = PAPER_RULES
    up, down, both = (
        dataclasses.astuple(rules.settings(0.93, 2.07, basis)) for basis in ('up', 'down', 'both')
    )
    np.testing.assert_allclose(both, np.sqrt(np.multiply(up, down)), rtol=1e-12)


def test_settings_are_clamped_to_the_limits():
    settings = PAPER_RULES.settings(None, 500.0, 'down')
    assert (settings.kp, settings.tr_s) == (100.0, 600.0)
    np.testing.assert_allclose(
        settings.ti_s, 61.0 / 5.13 * 500.0, rtol=1e-12
    )  # inside its limits: not clamped
    assert PAPER_RULES.settings(1e-6, None, 'up').ti_s == 0.01


def test_settings_use_only_the_time_constant_of_their_basis():
    rules = PAPER_RULES
    assert rules.settings(2.40, None, 'up') == rules.settings(2.40, 99.0, 'up')
    assert rules.settings(None, 5.13, 'down') == rules.settings(99.0, 5.13, 'down')


@pytest.mark.parametrize(
    ('t_up_s', 't_down_s', 'basis', 'message'),
    [
        (None, 5.13, 'both', r"basis 'both' needs a finite t_up_s > 0, got None"),
        (2.40, math.nan, 'down', r"basis 'down' needs a finite t_down_s > 0, got nan"),
        (-1.0, 5.13, 'up', r"basis 'up' needs a finite t_up_s > 0, got -1.0"),
        (2.40, 5.13, 'sideways', r"basis: expected one of up, down, both, got 'sideways'"),
    ],
)
def test_settings_refuse_missing_or_invalid_time_constants(t_up_s, t_down_s, basis, message):
    with pytest.raises(RulesError, match=message):
        PAPER_RULES.settings(t_up_s, t_down_s, basis)


def test_rules_refuse_a_law_that_does_not_fit_the_model():
    rules = PAPER_RULES
    with pytest.raises(
        RulesError, match="up.kp: model 'paper' needs a power law, got proportional"
    ):
        dataclasses.replace(rules, up={**rules.up, 'kp': Law('proportional', 4.0)})


def test_a_saturating_law_is_level_above_its_corner_time_and_proportional_below_it():
    law = Law('saturating', 60.0, 0.2)
    assert law(0.2) == pytest.approx(30.0) and law(1e4) == pytest.approx(60.0, rel=1e-4)
    assert law(1e-5) / 1e-5 == pytest.approx(60.0 / 0.2, rel=1e-4)
    saturating, _ = fit(expert_rows(PAPER_RULES, 'both'), model='saturating')
    for b in (0.0, -0.1):
        with pytest.raises(
            RulesError, match='down.kp: a saturating law needs a corner time b > 0 s$'
        ):
            dataclasses.replace(
                saturating, down={**saturating.down, 'kp': Law('saturating', 60.0, b)}
            )


# --- files
# ----------------------------------------------------------------------------------------
def test_dumped_rules_load_back_equal(tmp_path):
    rules, _ = fit(expert_rows(PAPER_RULES, 'both', scatter=0.2), model='power', source='a test')
    dump_rules(rules, tmp_path / 'fitted.yaml')
    assert load_rules(tmp_path / 'fitted.yaml') == rules
    dump_rules(PAPER_RULES, tmp_path / 'default.yaml')
    assert load_rules(tmp_path / 'default.yaml') == PAPER_RULES


@pytest.mark.parametrize(
    ('changes', 'message'),
    [
        ({'extra': 1}, r'rules: 1 unknown key \(expected model, provenance, up, down, limits\)'),
        ({'up__kp__c': 1.0}, r'up.kp: 1 unknown key \(expected a, b\)'),
        ({'down__kp__b': 1.0}, r'down.kp: 1 unknown key \(expected a\)'),
        ({'up__tr_s__b': None}, r'up.tr_s: missing b'),
        ({'limits': None}, r'rules: missing limits'),
        ({'up__kp__a': 'four'}, r'up.kp.a: expected a finite number, got a text$'),
        ({'up__kp__a': True}, r'up.kp.a: expected a finite number, got true or false'),
        ({'down__td_s__a': math.inf}, r'down.td_s.a: expected a finite number, got an infinite'),
        ({'down__td_s__a': -1.0}, r'down.td_s: coefficients must be finite with a >= 0'),
        ({'limits__kp': [0.01]}, r'limits.kp: expected \[low, high\], got a list of 1'),
        (
            {'limits__kp': [10.0, 1.0]},
            'limits.kp: expected finite 0 <= low <= high$',
        ),
        ({'model': 'fuzzy'}, r'model: expected one of paper, power, saturating, got another name'),
        ({'provenance': ''}, r'provenance: expected a non-empty text, got an empty text'),
        ({'down': [1, 2]}, r'down: expected a mapping, got a list'),
    ],
)
def test_load_rules_refuses_invalid_files_naming_the_key(tmp_path, changes, message):
    path = write_default_yaml(tmp_path, **changes)
    with pytest.raises(RulesError, match=f'rules file {path}: {message}'):
        load_rules(path)


def test_load_rules_refuses_unreadable_or_broken_files(tmp_path):
    with pytest.raises(
        RulesError, match='rules file .*missing.yaml: cannot read it: No such file'
    ):
        load_rules(tmp_path / 'missing.yaml')
    (tmp_path / 'broken.yaml').write_text('model: [paper\n')
    with pytest.raises(RulesError, match='broken.yaml: not valid YAML'):
        load_rules(tmp_path / 'broken.yaml')
    (tmp_path / 'list.yaml').write_text('- 1\n')
    with pytest.raises(RulesError, match='list.yaml: rules: expected a mapping, got a list'):
        load_rules(tmp_path / 'list.yaml')


# --- fitting
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize('model', ['paper', 'power', 'saturating'])
@pytest.mark.parametrize('basis', ['up', 'down'])
def test_fit_recovers_the_rules_that_tuned_the_rows_exactly(model, basis):
    truth, _ = fit(expert_rows(PAPER_RULES, 'both', scatter=0.3, seed=1), model=model)
    fitted, quality = fit(expert_rows(truth, basis), model=model)
    for setting in SETTINGS:
        np.testing.assert_allclose(
            dataclasses.astuple(getattr(fitted, basis)[setting])[1:],
            dataclasses.astuple(getattr(truth, basis)[setting])[1:],
            rtol=1e-7,
        )
        stat = quality.stat(basis, setting)
        assert stat.n == len(TABLE_2) and stat.rms_rel_error < 1e-9
        np.testing.assert_allclose(stat.r2, 1.0, atol=1e-12)
    assert [stat.rule for stat in quality.stats] == [f'R{k}' for k in range(1, 9)]
    assert (
        fitted.limits == PAPER_RULES.limits and fitted.model == model
    )  # the limits given, whatever file shipped


@pytest.mark.parametrize('model', ['paper', 'saturating'])
def test_fit_is_least_squares_in_each_laws_own_space(model):
    rows = expert_rows(PAPER_RULES, 'both', scatter=0.3, seed=2)
    rules, quality = fit(rows, model=model)

    def residual(
        basis, setting, law
    ):  # the space of the fit: log y for power/exponential, y for proportional
        t = np.array([getattr(row, f't_{basis}_s') for row in rows])
        y = np.array([getattr(row, setting) for row in rows])
        predicted = np.array([law(value) for value in t])
        return np.sum(
            (np.log(predicted) - np.log(y)) ** 2
            if law.kind != 'proportional'
            else (predicted - y) ** 2
        )

    for (basis, setting), rule in RULE_NAMES.items():
        law = getattr(rules, basis)[setting]
        best = residual(basis, setting, law)
        for nudge in (
            {'a': law.a * 1.01},
            {'a': law.a * 0.99},
            {'b': law.b * 1.01},
            {'b': law.b * 0.99},
        ):
            if law.kind == 'proportional' and 'b' in nudge:
                continue
            assert residual(basis, setting, dataclasses.replace(law, **nudge)) > best, rule
        stat = quality.stat(basis, setting)
        assert stat.rule == rule and 0.3 < stat.r2 < 1.0 and 0.05 < stat.rms_rel_error < 0.8


def test_fit_of_power_laws_refuses_a_zero_setting_but_the_paper_model_takes_it():
    rows = [
        dataclasses.replace(row, td_s=0.0) if row.actuator == 'AT63SR5' else row
        for row in expert_rows(PAPER_RULES, 'both')
    ]
    with pytest.raises(RulesError, match=r'R5 \(up.td_s\): a power law needs settings > 0, got 0'):
        fit(rows, model='power')
    _, quality = fit(rows, model='paper')
    assert quality.stat('down', 'td_s').n == 10


def test_fit_needs_three_rows_and_a_known_model():
    rows = expert_rows(PAPER_RULES, 'both')
    with pytest.raises(RulesError, match='at least 3 expert rows, got 2'):
        fit(rows[:2])
    with pytest.raises(
        RulesError, match="model: expected one of paper, power, saturating, got 'linear'"
    ):
        fit(rows, model='linear')


# --- expert tables
# --------------------------------------------------------------------------------
def test_read_expert_csv_takes_comments_blank_lines_and_extra_columns(tmp_path):
    path = tmp_path / 'expert.csv'
    path.write_text(
        '# tuned by hand\n' + EXPERT_HEADER + ',overshoot_pct\n'
        'R1-400, 2.40, 5.13, 9.6, 61, 0.07, 15.2, 0.3\n\n'
        '37-9,0.93,2.07,3.9,28,0,6.1,0.1\n'
    )
    assert read_expert_csv(path) == [
        ExpertRow('R1-400', 2.40, 5.13, 9.6, 61.0, 0.07, 15.2),
        ExpertRow('37-9', 0.93, 2.07, 3.9, 28.0, 0.0, 6.1),
    ]


@pytest.mark.parametrize(
    ('text', 'message'),
    [
        ('', 'is empty'),
        (EXPERT_HEADER + '\n', 'has a header but no rows'),
        ('actuator,t_up_s,kp\nA,1,2\n', 'missing column.s. t_down_s, ti_s, td_s, tr_s'),
        (EXPERT_HEADER + ',kp\nA,1,2,3,4,5,6,7\n', r'duplicated column.s. kp'),
        (EXPERT_HEADER + '\nA,1,2,3,4,5\n', 'line 2: 6 fields, the header has 7'),
        (EXPERT_HEADER + '\nA,1,2,three,4,5,6\n', r'line 2: kp is not a number'),
        (
            EXPERT_HEADER + '\n# c\nA,1,2,3,4,-5,6\n',
            r'line 3: td_s must be finite and >= 0$',
        ),
        (EXPERT_HEADER + '\nA,0,2,3,4,5,6\n', r'line 2: t_up_s must be finite and > 0$'),
        (EXPERT_HEADER + '\nA,1,inf,3,4,5,6\n', r'line 2: t_down_s must be finite and > 0$'),
        (EXPERT_HEADER + '\n,1,2,3,4,5,6\n', 'line 2: empty actuator name'),
    ],
)
def test_read_expert_csv_refuses_bad_tables_with_a_clear_message(tmp_path, text, message):
    path = tmp_path / 'expert.csv'
    path.write_text(text)
    with pytest.raises(RulesError, match=f'expert table {path}.*{message}'):
        read_expert_csv(path)


def test_read_expert_csv_refuses_a_missing_file(tmp_path):
    with pytest.raises(RulesError, match='expert table .*nope.csv: cannot read it: No such file'):
        read_expert_csv(tmp_path / 'nope.csv')


def test_shipped_rules_are_the_simulated_experts_and_stay_inside_the_controller_ranges():
    shipped = default_rules()
    assert 'simulated expert' in shipped.provenance and 'PROVISIONAL' not in shipped.provenance
    controller_ranges = {
        'kp': (0.01, 100.0),
        'ti_s': (0.01, 10000.0),
        'td_s': (0.0, 10.0),
        'tr_s': (0.0, 600.0),
    }
    for setting, (lo, hi) in controller_ranges.items():
        limit_lo, limit_hi = shipped.limits[setting]
        assert lo <= limit_lo < limit_hi <= hi / 1.5 + 1e-9, (
            setting
        )  # room for criterion (b): +50 %
    for t_up_s, t_down_s in ((0.11, 0.25), (2.40, 5.13), (7.88, 23.98)):
        for value in dataclasses.asdict(shipped.settings(t_up_s, t_down_s, 'both')).values():
            assert math.isfinite(value) and value >= 0.0
