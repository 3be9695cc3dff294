// positioner hmi: every page's script. Data is put in the page with textContent only (never as
// HTML), and every write carries the session's CSRF token; the server decides who may do what.
'use strict';

let session = { user: null, role: null, csrf: null };

function el(tag, text, cls) {
  const node = document.createElement(tag);
  if (text !== undefined && text !== null) node.textContent = String(text);
  if (cls) node.className = cls;
  return node;
}

function num(value, digits) {
  return value === null || value === undefined ? '' : Number(value).toFixed(digits);
}

function utc(seconds) {
  return new Date(seconds * 1000).toISOString().replace('T', ' ').replace(/\.\d+Z$/, 'Z');
}

function say(text, ok) {
  const box = document.getElementById('message');
  box.textContent = text || '';
  box.className = ok ? 'ok' : '';
}

async function post(path, body) {
  const response = await fetch(path, {
    method: 'POST',
    headers: { 'Content-Type': 'application/json', 'X-CSRF-Token': session.csrf || '' },
    body: JSON.stringify(body || {}),
    credentials: 'same-origin',
  });
  let data = {};
  try { data = await response.json(); } catch (e) { /* an empty answer */ }
  return { status: response.status, data };
}

async function loadSession() {
  session = await (await fetch('/api/session')).json();
  const who = document.getElementById('who');
  who.textContent = session.user ? `${session.user} (${session.role})` : 'viewing (not signed in)';
  document.getElementById('signin').hidden = !!session.user;
  document.getElementById('signout').hidden = !session.user;
  return session;
}

function valveName() {
  const path = decodeURIComponent(location.pathname).replace(/^\/valve/, '').replace(/\/history$/, '');
  return '/' + path.replace(/^\/+|\/+$/g, '');
}

function alarmBadges(alarms) {
  const span = el('span');
  for (const alarm of alarms) {
    const badge = el('span', alarm.name, `sev-${alarm.severity}`);
    badge.title = alarm.message;
    span.appendChild(badge);
  }
  return span;
}

function lastAutotune(last) {
  if (!last) return '';
  return `T_up ${num(last.t_up_s, 3)} s, T_down ${num(last.t_down_s, 3)} s, kp ${num(last.kp, 3)}, ${utc(last.at_s)}`;
}

// --- the overview
function overviewPage() {
  const body = document.querySelector('#cells tbody');
  const events = new EventSource('/events');
  events.onmessage = (event) => {
    const { cells } = JSON.parse(event.data);
    document.getElementById('count').textContent = `${cells.length} cells on the domain`;
    body.replaceChildren(...cells.map((row) => {
      const tr = el('tr', null, row.in_alarm ? 'alarm' : '');
      tr.dataset.ns = row.namespace;
      const link = el('a', row.namespace);
      link.href = '/valve' + row.namespace;
      const name = el('td');
      name.appendChild(link);
      const alarms = el('td', null, 'alarms');
      alarms.appendChild(alarmBadges(row.alarms));
      const failSafe = el('td', row.fail_safe === null ? '' : row.fail_safe ? 'FAIL-SAFE' : 'no', row.fail_safe ? 'failsafe' : '');
      tr.append(name, el('td', row.actuator, 'actuator'), el('td', row.mode, 'mode'),
        el('td', num(row.command_pct, 1), 'num'), el('td', num(row.setpoint_pct, 1), 'num'),
        el('td', num(row.travel_pct, 1), 'num travel'), alarms,
        el('td', lastAutotune(row.last_autotune), 'last-autotune'), failSafe);
      return tr;
    }));
  };
}

// --- a valve
function plot(target, title, labels, colours, height, xTime = true, xLabel = '') {
  const series = [{ label: xLabel }].concat(labels.map((label, i) => ({ label, stroke: colours[i], width: 1.5, spanGaps: true })));
  // one point (a valve's first autotune): an hour either side, not uPlot's span of years (it
  // widens a single time to 1000 days before asking)
  const pad = xTime ? 3600 : 1;
  const range = (u, min, max) => {
    const xs = u.data[0];
    return xs.length && xs[0] === xs[xs.length - 1] ? [xs[0] - pad, xs[0] + pad] : [min, max];
  };
  return new uPlot({ title, width: Math.min(900, window.innerWidth - 60), height, series,
    scales: { x: { time: xTime, range } } }, [[], ...labels.map(() => [])], target);
}

const KINDS = { autotune: 'autotune', signature: 'signature test', steptest: 'step test' };
let plotted = { id: null, chart: null };

function valvePage() {
  const ns = valveName();
  document.title = `positioner hmi: ${ns}`;
  document.getElementById('title').textContent = ns;
  document.getElementById('history-link').href = `/valve${ns}/history`;
  // travel last: drawn over the set point, which it follows
  const trend = plot(document.getElementById('trend'), 'set point, command, travel (%)',
    ['set point', 'command', 'travel'], ['#f08c00', '#868e96', '#1c7ed6'], 260);
  const drive = plot(document.getElementById('drive'), 'controller drive (-1..1)', ['drive'], ['#c2255c'], 120);
  const pressure = plot(document.getElementById('pressure'), 'chamber and supply pressure (kPa), while watched',
    ['chamber', 'supply'], ['#2f9e44', '#ae3ec9'], 180);
  const data = [[], [], [], []];
  const ddata = [[], []];
  const pdata = [[], [], []];
  const keep = (columns, now) => {
    while (columns[0].length && columns[0][0] < now - 60) columns.forEach((c) => c.shift());
  };
  const events = new EventSource('/events/valve' + ns);
  events.onmessage = (event) => {
    const view = JSON.parse(event.data);
    if (!view.row) { say(`${ns} is no longer on the domain`); return; }
    showValve(view.row);
    showJob(view.job, ns);
    const status = view.trend.status;
    for (const [t, travel, setpoint, command, driven] of status) {
      data[0].push(t); data[1].push(setpoint); data[2].push(command); data[3].push(travel);
      ddata[0].push(t); ddata[1].push(driven);
    }
    for (const [t, chamber, supply] of view.trend.state) {
      pdata[0].push(t); pdata[1].push(chamber); pdata[2].push(supply);
    }
    if (data[0].length) {
      const now = data[0][data[0].length - 1];
      keep(data, now); trend.setData(data); keep(ddata, now); drive.setData(ddata);
    }
    if (pdata[0].length) { keep(pdata, pdata[0][pdata[0].length - 1]); pressure.setData(pdata); }
    document.body.dataset.lastStamp = data[0].length ? data[0][data[0].length - 1] : '';
  };
  const act = async (path, body, what) => {
    say(`${what}...`, true);
    const { status, data: answer } = await post(`/api/valve${ns}/${path}`, body);
    if (status === 200 || status === 202) say(`${what}: ${answer.result}`, true);
    else say(`${what} refused (${status}): ${answer.error || 'no reason given'}`);
  };
  document.getElementById('setpoint-form').onsubmit = (e) => {
    e.preventDefault();
    act('setpoint', { value: Number(document.getElementById('setpoint').value) }, 'set point');
  };
  document.getElementById('mode-form').onsubmit = (e) => {
    e.preventDefault();
    act('mode', { mode: document.getElementById('mode').value }, 'mode');
  };
  document.getElementById('autotune-form').onsubmit = (e) => {
    e.preventDefault();
    document.getElementById('steps').replaceChildren();
    act('autotune', { method: document.getElementById('method').value,
      apply: document.getElementById('apply').checked }, 'autotune');
  };
  document.getElementById('signature-form').onsubmit = (e) => {
    e.preventDefault();
    act('signature', { ramp_kpa_s: Number(document.getElementById('ramp').value || 0) }, 'signature');
  };
  document.getElementById('steptest-form').onsubmit = (e) => {
    e.preventDefault();
    act('steptest', {}, 'step test');
  };
  document.getElementById('job-cancel').onclick = () => act('cancel', {}, 'cancel');
  document.getElementById('settings-form').onsubmit = (e) => {
    e.preventDefault();
    const body = {};
    for (const input of e.target.querySelectorAll('input')) {
      if (input.value !== '') body[input.name] = Number(input.value);
    }
    act('settings', body, 'settings');
  };
}

function showValve(row) {
  const summary = `${row.actuator} | mode ${row.mode} | command ${num(row.command_pct, 1)} % | set point ${num(row.setpoint_pct, 1)} % | travel ${num(row.travel_pct, 1)} % | drive ${num(row.drive, 3)}`
    + (row.fail_safe ? ' | FAIL-SAFE' : '') + (row.write_protect ? ' | write protected' : '')
    + (row.autotune_running ? ` | autotune running ${row.autotune_step}` : '');
  document.getElementById('summary').textContent = summary;
  const alarms = document.getElementById('alarms');
  alarms.replaceChildren(...(row.alarms.length ? row.alarms.map((a) => {
    const li = el('li');
    li.append(el('span', a.name, `sev-${a.severity}`), document.createTextNode(` ${a.message}`));
    return li;
  }) : [el('li', 'none')]));
  if (row.fail_safe) alarms.appendChild(el('li', `fail-safe: ${row.sim_message}`, 'failsafe'));
  const settings = document.querySelector('#settings tbody');
  settings.replaceChildren(...[['kp', row.kp, 4], ['ti_s', row.ti_s, 3], ['td_s', row.td_s, 4], ['tr_s', row.tr_s, 3]]
    .map(([name, value, digits]) => {
      const tr = el('tr');
      tr.append(el('th', name), el('td', num(value, digits), 'num'));
      tr.lastChild.id = `setting-${name}`;
      return tr;
    }));
}

function rows(target, entries) {
  target.replaceChildren(...entries.map((cells) => {
    const tr = el('tr');
    tr.append(...cells.map(([text, cls]) => el('td', text, cls)));
    return tr;
  }));
}

function showJob(job, ns) {
  const line = document.getElementById('job');
  const result = document.getElementById('result');
  const sigTable = document.getElementById('signature-result');
  const stepTable = document.getElementById('steptest-result');
  if (!job) { line.textContent = 'no experiment started from this HMI since it started'; return; }
  if (plotted.chart && plotted.id !== job.id) { // another job: the last one's plot goes
    plotted.chart.destroy(); plotted = { id: null, chart: null };
    const target = document.getElementById('job-plot');
    target.replaceChildren(); delete target.dataset.plotted;
  }
  const elapsed = job.state === 'done' ? '' : ` (${num(Date.now() / 1000 - job.started_s, 0)} s)`;
  const how = job.kind === 'autotune' ? `${job.options.method} ` : '';
  line.textContent = `${how}${KINDS[job.kind]} by ${job.user}: ${job.state}${elapsed}`;
  line.dataset.kind = job.kind;
  line.dataset.state = job.state;
  document.getElementById('steps').replaceChildren(...(job.kind === 'autotune' ? job.steps : []).map((s) =>
    el('li', `step ${s.step}: ${s.name} (${num(s.elapsed_s, 1)} s${s.travel_pct === null ? '' : `, travel ${num(s.travel_pct, 1)} %`})`, 'step')));
  stepTable.hidden = job.kind !== 'steptest';
  if (job.kind === 'steptest') {
    rows(stepTable.querySelector('tbody'), job.steps.filter((s) => s.from_pct !== null).map((s) => [
      [num(s.from_pct, 1), 'num'], [num(s.to_pct, 1), 'num'], [num(s.overshoot_pct, 3), 'num'],
      [s.settle_s === null ? 'not settled' : num(s.settle_s, 2), 'num settle'],
      [s.settle_tight_s === null ? 'not settled' : num(s.settle_tight_s, 2), 'num'],
      [num(s.ss_error_pct, 3), 'num'], [num(s.t63_s, 2), 'num'], [s.meets ? 'met' : 'missed']]));
  }
  sigTable.hidden = !(job.kind === 'signature' && job.result && job.result.success);
  if (!job.result) { result.textContent = ''; delete result.dataset.success; return; }
  const r = job.result;
  result.dataset.success = r.success ? 'true' : 'false';
  if (job.kind === 'autotune') {
    result.textContent = r.success
      ? `done: T_up ${num(r.t_up_s, 3)} s, T_down ${num(r.t_down_s, 3)} s, kp ${num(r.kp, 4)}, ti ${num(r.ti_s, 3)} s, td ${num(r.td_s, 4)} s (${r.controller_mode})`
      : `failed: ${r.message}`;
  } else if (job.kind === 'signature') {
    result.textContent = r.success ? `done in ${num(r.duration_s, 1)} s (${r.controller_mode})${r.absent_reason ? `; ${r.absent_reason}` : ''}` : `failed: ${r.message}`;
    rows(sigTable.querySelector('tbody'), [
      ['hysteresis %', r.hysteresis_pct, 3], ['friction kPa', r.friction_kpa, 2], ['friction N', r.friction_n, 1],
      ['bench range kPa', r.bench_low_kpa === null ? null : `${num(r.bench_low_kpa, 1)} .. ${num(r.bench_high_kpa, 1)}`],
      ['travel start kPa', r.travel_start_kpa, 1], ['travel end kPa', r.travel_end_kpa, 1], ['ramp kPa/s', r.ramp_kpa_s, 2],
    ].map(([name, value, digits]) => [[name], [digits === undefined ? (value ?? '') : num(value, digits), `num sig-${name.split(' ')[0]}`]]));
  } else {
    result.textContent = `${r.success ? 'done' : 'ended'}: ${r.message}`;
  }
  if (job.has_plot && plotted.id !== job.id) drawJobPlot(job, ns);
}

async function drawJobPlot(job, ns) {
  plotted.id = job.id;
  const answer = await fetch(`/api/valve${ns}/plot`);
  if (!answer.ok) return;
  const data = await answer.json();
  if (data.id !== plotted.id) return; // a newer job's
  const target = document.getElementById('job-plot');
  if (plotted.chart) plotted.chart.destroy();
  target.replaceChildren();
  if (job.kind === 'signature') {
    // one x of both branches' pressures, sorted; each branch null where the other's points are
    const points = [];
    for (const [index, branch] of [data.rising, data.falling].entries()) {
      branch.pressure_kpa.forEach((p, i) => points.push([p, index, branch.travel_pct[i]]));
    }
    points.sort((a, b) => a[0] - b[0]);
    const columns = [points.map((p) => p[0]), points.map((p) => (p[1] === 0 ? p[2] : null)),
      points.map((p) => (p[1] === 1 ? p[2] : null))];
    plotted.chart = plot(target, 'signature: travel (%) against chamber pressure (kPa)', ['rising', 'falling'],
      ['#e8590c', '#1c7ed6'], 300, false, 'kPa');
    plotted.chart.setData(columns);
  } else {
    plotted.chart = plot(target, 'step test: command, set point, travel (%) against time (s)',
      ['command', 'set point', 'travel'], ['#868e96', '#f08c00', '#1c7ed6'], 280, false, 's');
    plotted.chart.setData([data.t_s, data.command_pct, data.setpoint_pct, data.travel_pct]);
  }
  target.dataset.plotted = job.kind;
}

// --- a valve's history
async function historyPage() {
  const ns = valveName();
  document.getElementById('title').textContent = `${ns}: history`;
  const answer = await fetch(`/api/valve${ns}/history`);
  if (!answer.ok) { say((await answer.json()).error); return; }
  const { autotunes, signatures, alarms } = await answer.json();
  document.querySelector('#autotunes tbody').replaceChildren(...autotunes.map((a) => {
    const tr = el('tr');
    tr.append(el('td', utc(a.at_s)), el('td', a.user), el('td', a.method), el('td', a.success ? 'ok' : 'failed'),
      el('td', num(a.t_up_s, 3), 'num'), el('td', num(a.t_down_s, 3), 'num'), el('td', num(a.kp, 4), 'num kp'),
      el('td', num(a.ti_s, 3), 'num'), el('td', num(a.td_s, 4), 'num'), el('td', num(a.tr_s, 3), 'num'),
      el('td', a.applied ? 'yes' : 'no'), el('td', a.message));
    return tr;
  }));
  rows(document.querySelector('#signatures tbody'), signatures.map((s) => [
    [utc(s.at_s)], [s.user], [s.success ? 'ok' : 'failed'], [num(s.hysteresis_pct, 3), 'num'],
    [num(s.friction_kpa, 2), 'num friction'], [num(s.friction_n, 1), 'num'], [num(s.bench_low_kpa, 1), 'num'],
    [num(s.bench_high_kpa, 1), 'num'], [s.message]]));
  document.querySelector('#alarm-events tbody').replaceChildren(...alarms.map((a) => {
    const tr = el('tr');
    tr.append(el('td', utc(a.at_s)), el('td', a.alarm), el('td', a.severity, `sev-${a.severity}`), el('td', a.raised ? 'raised' : 'cleared'));
    return tr;
  }));
  const ok = autotunes.filter((a) => a.success);
  const chart = plot(document.getElementById('chart'), 'identified time constants (s)', ['T_up', 'T_down'], ['#1c7ed6', '#e8590c'], 220);
  chart.setData([ok.map((a) => a.at_s), ok.map((a) => a.t_up_s), ok.map((a) => a.t_down_s)]);
  // friction in N when every signature had the area, else in kPa: a rising friction is wear
  const measured = signatures.filter((s) => s.success && s.friction_kpa !== null);
  const inNewton = measured.length > 0 && measured.every((s) => s.friction_n !== null);
  const unit = inNewton ? 'N' : 'kPa';
  const friction = plot(document.getElementById('friction-chart'), `friction (${unit}) from the signatures`,
    [`friction ${unit}`], ['#c2255c'], 220);
  friction.setData([measured.map((s) => s.at_s), measured.map((s) => (inNewton ? s.friction_n : s.friction_kpa))]);
  document.getElementById('friction-chart').dataset.points = String(measured.length);
}

// --- the audit log
async function auditPage() {
  const { audit: entries } = await (await fetch('/api/audit')).json();
  document.querySelector('#audit tbody').replaceChildren(...entries.slice().reverse().map((a) => {
    const tr = el('tr');
    tr.append(el('td', utc(a.at_s)), el('td', a.user), el('td', a.role), el('td', a.valve),
      el('td', a.action), el('td', a.detail), el('td', a.result));
    return tr;
  }));
}

// --- sign-in
function loginPage() {
  if (session.token_sign_in) document.getElementById('token-hint').hidden = false;
  const signIn = async (name, password) => {
    const { status, data } = await post('/api/login', { name, password });
    if (status === 200) { location.href = '/'; return; }
    say(`sign-in refused (${status}): ${data.error || ''}`);
  };
  const token = new URLSearchParams(location.hash.slice(1)).get('token');
  if (token) { window.history.replaceState(null, '', '/login'); signIn('', token); }
  document.getElementById('login-form').onsubmit = (e) => {
    e.preventDefault();
    signIn(document.getElementById('name').value, document.getElementById('password').value);
  };
}

// A form is never submitted by the browser itself: a click before the page's handlers are in
// place (they wait for the session) would otherwise reload the page and lose the action.
document.addEventListener('submit', (e) => e.preventDefault(), true);

document.addEventListener('DOMContentLoaded', async () => {
  await loadSession();
  document.getElementById('signout').onclick = async () => { await post('/api/logout'); location.reload(); };
  await ({ overview: overviewPage, valve: valvePage, history: historyPage, audit: auditPage, login: loginPage })[document.body.dataset.page]();
  document.body.dataset.ready = 'true'; // the session known, every handler in place
});
