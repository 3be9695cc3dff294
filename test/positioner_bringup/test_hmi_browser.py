"""`positioner hmi` in a real browser (Debian's chromium, driven by Playwright) on a live plant
of two cells: the overview lists both with their actuators; a write before signing in is refused
on the page with its reason; signed in with the access token as engineer, an autotune started
from a valve's page shows its steps, its result and the new kp, a signature its figures and its
loop, a step test its table and response with the set point of before restored, which the
history (with the friction plot) and the audit log then hold; a supply lost on that valve turns
its row to alarm within 2 s. The 400 Hz state is subscribed only while the valve page is open.

Screenshots go to the test's folder, and to $POSITIONER_HMI_SCREENSHOTS if set (docs/ takes them
so)."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
import uuid
from pathlib import Path

import pytest
from hmi_process import start_hmi
from rclpy.parameter import Parameter

from positioner_runtime.processes import stop_processes
from positioner_runtime.names import HMI_NODE, SIM_NODE, STATE_TOPIC

pytestmark = pytest.mark.ros

CHROMIUM = shutil.which('chromium') or '/usr/bin/chromium'
FAST, SLOW = 'AT63SR5 Air Torque', 'R250 Polna'
#: The plant's first statuses on a loaded machine; an autotune of the fast actuator takes ~3 s,
#: its signature at RAMP_KPA_S ~10 s, its step test at most 12 s (steptest.plan).
START_S, AUTOTUNE_S, SIGNATURE_S, STEPTEST_S = 60.0, 90.0, 120.0, 60.0
RAMP_KPA_S = 200.0


@pytest.fixture
def chromium() -> str:
    if not os.access(CHROMIUM, os.X_OK):
        reason = f'no chromium at {CHROMIUM} (apt-get install chromium; make setup does as root)'
        if os.environ.get('CI'):
            pytest.fail(f'CI: {reason}')
        pytest.skip(reason)
    return CHROMIUM


@pytest.fixture
def plant(tmp_path):
    """Two cells under a namespace of the test's own; the plant process, stopped at the end."""
    scope = f'/h{uuid.uuid4().hex[:6]}'
    plant_file = tmp_path / 'plant.yaml'
    plant_file.write_text(f'{scope[1:]}/valve_a: {FAST}\n{scope[1:]}/valve_b: {SLOW}\n')
    process = subprocess.Popen(
        ['positioner', 'plant', '--file', str(plant_file)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    yield scope
    stop_processes([process])


@pytest.fixture
def hmi(plant, tmp_path):
    """``positioner hmi -n <plant>`` on a free port: (url, token, scope)."""
    process, url, token = start_hmi(
        ['-n', plant, '--db', str(tmp_path / 'hmi.sqlite')], tmp_path / 'hmi.log'
    )
    yield url, token, plant
    stop_processes([process])


def screenshot(page, tmp_path: Path, name: str) -> None:
    page.screenshot(path=str(tmp_path / name), full_page=True)
    folder = os.environ.get('POSITIONER_HMI_SCREENSHOTS')
    if folder:
        shutil.copyfile(tmp_path / name, Path(folder) / name)


def open_page(page, url: str) -> None:
    """Go to ``url`` and wait until its script has the session and every handler in place: a
    click before that (the session's fetch still out on a busy machine) did nothing."""
    from playwright.sync_api import expect

    page.goto(url)
    expect(page.locator('body')).to_have_attribute('data-ready', 'true', timeout=10_000)


def hmi_state_subscriptions(probe, topic: str) -> int:
    return sum(info.node_name == HMI_NODE for info in probe.get_subscriptions_info_by_topic(topic))


def test_autotune_from_the_browser_then_a_lost_supply_shows_as_alarm(
    chromium, hmi, probe, services, wait, tmp_path
):
    from playwright.sync_api import expect, sync_playwright

    url, token, scope = hmi
    valve_a, valve_b = f'{scope}/valve_a', f'{scope}/valve_b'
    state_topic = f'{valve_a}/{STATE_TOPIC}'
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium, args=['--no-sandbox'])
        try:
            page = browser.new_page(viewport={'width': 1280, 'height': 900})
            errors: list[str] = []  # the page's script never fails
            page.on('pageerror', lambda err: errors.append(str(err)))
            page.on('console', lambda m: errors.append(m.text) if m.type == 'error' else None)
            open_page(page, url + '/')
            row_a = page.locator(f'tr[data-ns="{valve_a}"]')
            expect(row_a.locator('td.actuator')).to_have_text(FAST, timeout=START_S * 1000)
            expect(page.locator(f'tr[data-ns="{valve_b}"] td.actuator')).to_have_text(
                SLOW, timeout=START_S * 1000
            )
            expect(row_a.locator('td.mode')).to_have_text('auto')
            assert hmi_state_subscriptions(probe, state_topic) == 0  # the overview: statuses only

            open_page(page, f'{url}/valve{valve_a}')  # not signed in: viewing only
            page.click('#autotune-start')
            expect(page.locator('#message')).to_have_text(
                'autotune refused (401): sign in as engineer to autotune', timeout=10_000
            )
            errors.clear()  # the browser logs the 401 asked for

            open_page(page, f'{url}/login#token={token}')
            expect(page.locator('#who')).to_have_text('token (engineer)', timeout=10_000)

            open_page(page, f'{url}/valve{valve_a}')
            assert wait(lambda: hmi_state_subscriptions(probe, state_topic) == 1, 10.0), errors
            page.select_option('#method', 'quick')
            page.click('#autotune-start')
            expect(page.locator('#message')).to_contain_text('autotune: started', timeout=10_000)
            expect(page.locator('#steps li')).not_to_have_count(0, timeout=AUTOTUNE_S * 1000)
            result = page.locator('#result[data-success="true"]')
            expect(result).to_contain_text('done: T_up', timeout=AUTOTUNE_S * 1000)
            assert page.locator('#steps li').count() >= 2, page.locator('#steps').inner_text()
            # the page rounds the result's kp: each view is held to its own rounding of it
            kp_value = page.request.get(f'{url}/api/valve{valve_a}').json()['job']['result']['kp']
            kp = f'{kp_value:.4f}'
            assert f'kp {kp},' in result.inner_text()
            expect(page.locator('#setting-kp')).to_have_text(kp, timeout=5_000)  # applied

            page.fill('#ramp', str(RAMP_KPA_S))
            page.click('#signature-start')
            expect(page.locator('#message')).to_contain_text('signature: started', timeout=10_000)
            expect(page.locator('#job')).to_contain_text('signature test by token: running')
            done = page.locator('#result[data-success="true"]')
            expect(done).to_contain_text('done in', timeout=SIGNATURE_S * 1000)
            signature = page.request.get(f'{url}/api/valve{valve_a}').json()['job']['result']
            assert 0.0 < signature['hysteresis_pct'] < 100.0 and signature['friction_kpa'] > 0
            assert signature['friction_n'] > 0  # the preset's area: the HMI knows the actuator
            friction = f"{signature['friction_kpa']:.2f}"
            expect(page.locator('#signature-result td.sig-friction').first).to_have_text(friction)
            expect(page.locator('#job-plot[data-plotted="signature"] canvas')).to_have_count(1)
            screenshot(page, tmp_path, 'hmi_valve.png')

            page.fill('#setpoint', '50')
            page.click('#setpoint-form button')
            expect(page.locator('#message')).to_have_text('set point: ok', timeout=10_000)
            page.click('#steptest-start')
            expect(page.locator('#message')).to_contain_text('step test: started', timeout=10_000)
            expect(page.locator('#result')).to_contain_text(
                'set point 50 % restored', timeout=STEPTEST_S * 1000
            )
            expect(page.locator('#steptest-result tbody tr')).to_have_count(6)
            expect(page.locator('#job-plot[data-plotted="steptest"] canvas')).to_have_count(1)
            steps = page.request.get(f'{url}/api/valve{valve_a}').json()['job']['result']['steps']
            assert all(0.0 < s['settle_s'] < s['duration_s'] for s in steps), steps
            screenshot(page, tmp_path, 'hmi_steptest.png')

            open_page(page, f'{url}/valve{valve_a}/history')
            expect(page.locator('#autotunes tbody tr td.kp')).to_have_text(kp, timeout=5_000)
            expect(page.locator('#signatures tbody tr td.friction')).to_have_text(friction)
            expect(page.locator('#friction-chart[data-points="1"] canvas')).to_have_count(1)
            screenshot(page, tmp_path, 'hmi_history.png')
            open_page(page, f'{url}/audit')
            audit = page.locator('#audit tbody')
            expect(audit).to_contain_text('autotune result', timeout=5_000)
            expect(audit).to_contain_text(f'kp {kp_value:.4g}')
            expect(audit).to_contain_text(f"friction {signature['friction_kpa']:.2f} kPa")
            expect(audit).to_contain_text('steptest result')
            assert wait(lambda: hmi_state_subscriptions(probe, state_topic) == 0, 10.0)

            open_page(page, url + '/')
            expect(row_a).not_to_have_class('alarm', timeout=10_000)
            cell = services(probe, valve_a)
            results = cell.set_parameters(SIM_NODE, Parameter('fault_supply_factor', value=0.0))
            assert results[0].successful, results[0].reason
            injected = time.monotonic()
            expect(row_a).to_have_class('alarm', timeout=2_000)
            took_s = time.monotonic() - injected
            expect(row_a.locator('td.alarms')).to_contain_text('supply_pressure')
            expect(page.locator(f'tr[data-ns="{valve_b}"]')).not_to_have_class('alarm')
            expect(row_a.locator('td.last-autotune')).to_contain_text(f'kp {kp_value:.3f}')
            screenshot(page, tmp_path, 'hmi_overview.png')
            print(f'supply lost -> alarm row in the browser: {took_s:.2f} s')
            assert not errors, errors
        finally:
            browser.close()
