// goniod's web page (docs/web.md). It uses only the public API (docs/api.md): whatever it shows, a
// script can read too. No framework and no build step; dygraphs (Debian's libjs-dygraphs) draws
// the plot. Every text from goniod goes into the page as textContent, never as HTML.
import { makePlot } from './plot.js';

const TOKEN_KEY = 'gonio.token';   // sessionStorage: kept for this tab only
const RUNS_PAGE = 20;              // runs per page of the table (the API's limit)
const PROBE_MS = 1000;             // while goniod cannot be reached: one GET /v1/status a second
const EVENT_KINDS = ['state', 'device', 'reference', 'point', 'fault', 'command', 'fit', 'estop', 'message'];
const FINAL = new Set(['completed', 'aborted', 'failed']);
const MAX_LOG = 2000;              // event log lines kept in the page

const $ = (id) => document.getElementById(id);

const S = {
  token: sessionStorage.getItem(TOKEN_KEY) || '',
  rig: null,
  status: null,
  online: true,
  offlineSince: 0,
  probing: false,
  es: null,
  lastEventId: 0,
  runs: { after: null, rows: [], next: null, rigTimes: new Map() },
  open: null,
  statusTimer: null,
  // For the tests and the bench (tests/web, bench/bench_web.py): what the plot holds.
  stats: { plotted: 0, samples: 0, fitLines: 0, plottedAt: {}, draws: 0, readyAt: 0, stream: '' },
};
window.gonio = S.stats;

// ---------------------------------------------------------------- formatting

function el(tag, text, cls) {
  const e = document.createElement(tag);
  if (text !== undefined && text !== null) e.textContent = String(text);
  if (cls) e.className = cls;
  return e;
}

function duration(seconds) {
  if (!(seconds >= 0) || !isFinite(seconds)) return '-';
  if (seconds < 60) return `${seconds.toFixed(1)} s`;
  const s = Math.round(seconds);
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), r = s % 60;
  return h > 0 ? `${h} h ${String(m).padStart(2, '0')} min` : `${m} min ${String(r).padStart(2, '0')} s`;
}

function clock(iso) {
  if (!iso) return new Date().toLocaleTimeString();
  const d = new Date(iso);
  return isNaN(d) ? iso : d.toLocaleTimeString();
}

function number(x, digits = 4) {
  if (x === null || x === undefined || !isFinite(x)) return '-';
  return Math.abs(x) >= 1e4 || (Math.abs(x) < 1e-3 && x !== 0) ? x.toExponential(digits - 1) : x.toPrecision(digits);
}

function angle(x) { return x === undefined || x === null ? '-' : `${Number(x).toFixed(3)} deg`; }

// A planned angle as the plan wrote it (stored doubles like 59.99999999999999 read 60).
function planned(x) { return String(Math.round(Number(x) * 1e6) / 1e6); }

// ---------------------------------------------------------------- the API

class Unreachable extends Error {}

// One request. Network failures mark goniod unreachable (and throw Unreachable); HTTP errors come
// back as {ok: false, status, data} with goniod's {"error": {...}} in data.
async function api(path, { method = 'GET', json, auth = false } = {}) {
  const headers = {};
  if (auth && S.token) headers.Authorization = 'Bearer ' + S.token;
  let body;
  if (json !== undefined) {
    headers['Content-Type'] = 'application/json';
    body = JSON.stringify(json);
  }
  let res, text;
  try {
    res = await fetch(path, { method, headers, body, cache: 'no-store' });
    text = await res.text();
  } catch (e) {
    connectionLost();
    throw new Unreachable(String(e));
  }
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch { data = text; }
  }
  if (!S.online) connectionBack();
  if (res.status === 401 && auth) tokenRefused();
  return { ok: res.ok, status: res.status, data };
}

function errorText(r) {
  return r.data && r.data.error ? r.data.error.message : `HTTP ${r.status}`;
}

// Every page of a paged list (docs/api.md, "Pages"), from `after` on.
async function allPages(path, key, limit, after) {
  const rows = [];
  let cursor = after;
  for (;;) {
    const sep = path.includes('?') ? '&' : '?';
    const r = await api(`${path}${sep}limit=${limit}` + (cursor !== null && cursor !== undefined ? `&after=${cursor}` : ''));
    if (!r.ok) throw new Error(errorText(r));
    rows.push(...r.data[key]);
    if (r.data.next === null || r.data.next === undefined) return rows;
    cursor = r.data.next;
  }
}

// ---------------------------------------------------------------- connection

function connectionLost() {
  if (S.online) {
    S.online = false;
    S.offlineSince = Date.now();
  }
  renderConnection();
  probe();
}

async function probe() {
  if (S.probing) return;
  S.probing = true;
  while (!S.online) {
    try {
      const res = await fetch('/v1/status', { cache: 'no-store' });
      if (res.ok) {
        S.probing = false;
        connectionBack();
        return;
      }
    } catch { /* still down */ }
    renderConnection();
    await new Promise((resolve) => setTimeout(resolve, PROBE_MS));
  }
  S.probing = false;
}

function connectionBack() {
  if (S.online) return;
  S.online = true;
  const was = S.offlineSince;
  renderConnection();
  const banner = $('connection');
  banner.hidden = false;
  banner.className = 'banner good';
  banner.textContent = `goniod is back (it could not be reached from ${new Date(was).toLocaleTimeString()} to ` +
      `${new Date().toLocaleTimeString()}): the page caught up with what happened meanwhile.`;
  setTimeout(() => { if (S.online) banner.hidden = true; }, 8000);
  // Catch up: the rig (goniod may have restarted on another rig file), the status, the runs, the
  // open run's samples and events after what the page has; the stream resumes at its last id.
  start().catch(() => {});
}

function renderConnection() {
  const banner = $('connection');
  if (S.online) {
    if (banner.classList.contains('bad')) banner.hidden = true;
  } else {
    banner.hidden = false;
    banner.className = 'banner bad';
    const since = new Date(S.offlineSince).toLocaleTimeString();
    banner.textContent = `goniod cannot be reached at ${location.host} since ${since}: it is not running, or ` +
        `restarting. The page retries every second and shows what it last saw; the buttons do nothing until then.`;
    const pill = $('daemon-state');
    pill.textContent = 'unreachable';
    pill.className = 'pill offline';
  }
  renderControls();
}

// The live stream (GET /v1/events): EventSource reconnects by itself and sends Last-Event-ID, so
// goniod sends what the page missed. A refusal (503: every stream taken) closes it: retried here.
// The tabs of one browser share one stream: a browser opens at most 6 connections to one address,
// and a stream per tab would starve the sixth tab's requests. The tab holding the lock (Web Locks)
// follows goniod and passes each event on (BroadcastChannel); when it closes, another tab takes
// the lock and follows from the last id it saw. Where the browser has no locks (plain http to a
// remote address is not a secure context), each tab follows on its own.
let channel = null;
let leader = false;

function follow() {
  if (!channel && 'BroadcastChannel' in window && navigator.locks) {
    channel = new BroadcastChannel('gonio-events');
    channel.onmessage = (m) => onEvent({ data: m.data });
    S.stats.stream = 'shared';
    navigator.locks.request('gonio-events', () => new Promise(() => {  // held until the tab closes
      leader = true;
      S.stats.stream = 'own';
      openStream();
    })).catch(() => {});
    return;
  }
  if (!channel) S.stats.stream = 'own';
  if (!channel || leader) openStream();
}

function openStream() {
  if (S.es && S.es.readyState !== EventSource.CLOSED) return;
  const es = new EventSource(`/v1/events?after=${S.lastEventId}`);
  S.es = es;
  const pass = (message) => {
    if (channel) channel.postMessage(message.data);  // not to this tab itself
    onEvent(message);
  };
  for (const kind of EVENT_KINDS) es.addEventListener(kind, pass);
  es.onerror = () => {
    if (es.readyState === EventSource.CLOSED) {
      S.es = null;
      setTimeout(openStream, 5000);
    }
    // Is goniod gone, or only the stream? The status says, and starts the probe if needed.
    api('/v1/status').catch(() => {});
  };
}

function onEvent(message) {
  let e;
  try { e = JSON.parse(message.data); } catch { return; }
  if (e.id && e.id <= S.lastEventId) return;  // seen (a reconnect's catch-up overlaps nothing, but be sure)
  if (e.id) S.lastEventId = e.id;
  if (e.kind === 'estop') showEstopEvent(e);
  if (e.kind === 'point') pointIntoStatus(e);
  else scheduleStatus();  // a point's event carries the progress: no GET /v1/status per point
  updateRunRow(e);
  // A run that starts is followed unless the operator chose one (the address names it) that
  // still goes on: a page left open on the rig shows the sweep under way.
  if (e.kind === 'state' && e.run_id && e.data && e.data.state === 'running' && (!S.open ||
      (S.open.id !== e.run_id && !routeFromHash() && S.open.run && FINAL.has(S.open.run.state)))) {
    openRun(e.run_id).catch(() => {});
    return;
  }
  const o = S.open;
  if (!o || !(e.run_id === o.id || e.run_id === 0)) return;
  if (e.id && e.id <= o.lastRunEventId) return;
  o.events.push(e);
  if (e.id) o.lastRunEventId = e.id;
  renderEvents(o);
  if (e.run_id !== o.id) return;
  if (e.kind === 'point') {
    o.progress = e.data;
    if (o.run && e.data && e.data.done > o.run.samples) {
      o.run.samples = e.data.done;
      o.run.cursor = e.data.done;
    }
    if (o.run) renderRunHead(o);
    loadSamples(o).catch(() => {});
  } else if (e.kind === 'state' || e.kind === 'estop') {
    refreshRun(o).catch(() => {});
  } else if (e.kind === 'fit' && e.data && (e.data.state === 'done' || e.data.state === 'failed')) {
    loadFits(o).catch(() => {});
  }
}

// ---------------------------------------------------------------- token and controls

function tokenRefused() {
  S.token = '';
  sessionStorage.removeItem(TOKEN_KEY);
  renderToken('goniod refused the token: type it again (the first line of goniod\'s token file)');
}

function renderToken(message) {
  $('token-state').textContent = message || (S.token ? 'controls on (token kept for this tab)' : 'read-only: no token');
  $('token-forget').hidden = !S.token;
  $('token-input').value = '';
  renderControls();
}

function estopUsable() {
  return !(S.rig && S.rig.api && S.rig.api.estop_needs_token) || !!S.token;
}

function renderControls() {
  const offline = !S.online;
  const reason = offline ? 'goniod cannot be reached'
      : !S.token ? 'read-only: type goniod\'s token above to steer the rig' : '';
  for (const b of document.querySelectorAll('.needs-token')) {
    if (reason) {
      b.disabled = true;
      b.title = reason;
    } else {
      b.title = '';
      b.disabled = false;
    }
  }
  // Buttons that also depend on the open run's state or on a checked plan.
  const o = S.open;
  const st = o && o.run ? o.run.state : '';
  if (!reason) {
    $('pause').disabled = !(st === 'running' || st === 'queued');
    $('resume').disabled = !(st === 'paused' || st === 'suspended');
    $('abort').disabled = !(st && !FINAL.has(st));
    $('plan-queue').disabled = !S.checkedPlan;
    $('fit-start').disabled = !(o && o.samples.length > 0);
  }
  $('controls-reason').textContent = reason || (st && FINAL.has(st) ? `run ${o.id} is ${st}: nothing to steer` : '');
  const stop = $('estop');
  const stopReason = $('estop-reason');
  if (!estopUsable()) {
    stop.disabled = true;
    stop.title = 'this rig\'s stop needs the token';
    stopReason.hidden = false;
    stopReason.textContent = 'needs the token on this rig ([api] estop_needs_token): type it, or use the rig\'s hardware stop';
  } else {
    stop.disabled = false;
    stop.title = 'stops every axis at once';
    stopReason.hidden = true;
  }
}

async function command(verb) {
  const o = S.open;
  if (!o) return;
  const out = $('command-result');
  out.textContent = `${verb}...`;
  out.className = 'small';
  try {
    const r = await api(`/v1/runs/${o.id}/${verb}`, { method: 'POST', auth: true });
    out.className = r.ok ? 'small accepted' : 'small refused';
    out.textContent = r.ok ? `${verb} accepted (run ${o.id} was ${r.data.was || '?'})` : `${verb} refused: ${errorText(r)}`;
    await refreshRun(o);
  } catch (e) {
    out.className = 'small refused';
    out.textContent = `${verb} not sent: goniod cannot be reached`;
  }
}

let abortArmed = null;
function abortClicked() {
  const b = $('abort');
  if (!abortArmed) {
    b.textContent = 'Confirm abort';
    abortArmed = setTimeout(() => { abortArmed = null; b.textContent = 'Abort'; }, 5000);
    return;
  }
  clearTimeout(abortArmed);
  abortArmed = null;
  b.textContent = 'Abort';
  command('abort');
}

// One click, no confirmation: the stop goes out at once, with the token when the page has one.
async function emergencyStop() {
  const banner = $('estop-result');
  banner.hidden = false;
  banner.className = 'banner warn';
  banner.textContent = 'emergency stop sent...';
  try {
    const r = await api('/v1/estop', { method: 'POST', auth: true });
    renderEstopReply(r);
  } catch {
    banner.className = 'banner bad';
    banner.textContent = 'The emergency stop could not be sent: goniod cannot be reached. Use the rig\'s hardware stop.';
  }
  scheduleStatus();
}

function renderEstopReply(r) {
  const banner = $('estop-result');
  banner.replaceChildren();
  if (r.status === 401) {
    banner.className = 'banner bad';
    banner.textContent = 'The emergency stop was refused: this rig\'s stop needs the token. Use the rig\'s hardware stop.';
    return;
  }
  const axes = (r.data && r.data.axes) || [];
  const confirmed = r.data && r.data.confirmed;
  banner.className = confirmed ? 'banner good' : 'banner bad';
  // The headline says what to do; goniod's whole message stays below each unconfirmed axis.
  const unconfirmed = axes.filter((a) => !a.confirmed).map((a) => a.axis);
  banner.append(el('span', confirmed
      ? `Emergency stop at ${new Date().toLocaleTimeString()}: every axis confirmed its stop. Resuming the run re-homes the axes.`
      : unconfirmed.length
        ? `Emergency stop NOT confirmed: stop ${unconfirmed.join(', ')} by hand, with the controller's stop input or its motor power.`
        : `Emergency stop NOT confirmed: ${errorText(r)}`));
  const list = el('ul');
  for (const a of axes) {
    const ms = a.seconds !== undefined ? ` (${(a.seconds * 1000).toFixed(1)} ms)` : '';
    const li = el('li', a.confirmed ? `${a.axis}: stopped${ms}` : `${a.axis}: NOT confirmed - ${a.action || 'stop it by hand'}`,
                  a.confirmed ? '' : 'unconfirmed');
    if (!a.confirmed) li.append(el('div', a.error || 'the controller did not answer', 'detail'));
    list.append(li);
  }
  banner.append(list);
}

// A stop from another client (gonioctl estop, another page) shows here too.
function showEstopEvent(e) {
  const banner = $('estop-result');
  if (!banner.hidden && Date.now() - (banner.shownAt || 0) < 2000) return;  // this page's own stop
  const d = e.data || {};
  const axes = (d.axes || []).map((a) => ({ ...a, action: a.confirmed ? '' : `stop ${a.axis} by hand: its controller's stop input, or its motor power` }));
  renderEstopReply({ status: d.confirmed ? 200 : 502, data: { confirmed: d.confirmed, axes, error: { message: e.message } } });
  banner.hidden = false;
  banner.shownAt = Date.now();
}

// ---------------------------------------------------------------- status

function scheduleStatus() {
  if (S.statusTimer) return;
  S.statusTimer = setTimeout(async () => {
    S.statusTimer = null;
    await loadStatus().catch(() => {});
  }, 250);
}

// The progress a point's event carries (done, total, rig time, time left) into the status the
// page last read, which is otherwise read again only on other events and every 5 s: with pages
// open, goniod answers one request per page and point (the new samples), not two.
function pointIntoStatus(e) {
  const st = S.status;
  const d = e.data || {};
  if (!st || st.run_id !== e.run_id || !(d.done > st.points_done)) return;
  Object.assign(st, { points_done: d.done, points_total: d.total ?? st.points_total, last_point: d.point ?? st.last_point,
                      rig_time: d.rig_time ?? st.rig_time, estimated_left: d.estimated_left ?? st.estimated_left });
  renderStatus();
}

async function loadStatus() {
  const r = await api('/v1/status');
  if (!r.ok) return;
  S.status = r.data;
  renderStatus();
}

function renderStatus() {
  const st = S.status;
  if (!st) return;
  const pill = $('daemon-state');
  if (!S.online) return;
  if (st.estopped) {
    pill.textContent = 'EMERGENCY STOP';
    pill.className = 'pill estopped';
  } else {
    pill.textContent = st.run_id ? `${st.state}: run ${st.run_id}, ${st.points_done}/${st.points_total}` : st.state;
    pill.className = `pill ${st.state}`;
  }
  if (S.open) renderProgress(S.open);
}

// ---------------------------------------------------------------- runs table

async function allRunIds() {
  const runs = await allPages('/v1/runs', 'runs', 1000, null);
  return runs.map((r) => r.id);
}

async function showRuns(after) {
  const r = await api(`/v1/runs?limit=${RUNS_PAGE}` + (after !== null ? `&after=${after}` : ''));
  if (!r.ok) return;
  S.runs.after = after;
  S.runs.rows = r.data.runs;
  S.runs.next = r.data.next;
  renderRuns();
}

// The last page: the cursor before the last RUNS_PAGE runs (the API pages oldest first).
async function showLatestRuns() {
  const ids = await allRunIds();
  await showRuns(ids.length > RUNS_PAGE ? ids[ids.length - RUNS_PAGE - 1] : null);
}

async function showPreviousRuns() {
  if (!S.runs.rows.length || S.runs.after === null) return;
  const ids = await allRunIds();
  const at = ids.indexOf(S.runs.rows[0].id);
  await showRuns(at - RUNS_PAGE - 1 >= 0 ? ids[at - RUNS_PAGE - 1] : null);
}

function runRigTime(run) {
  if (S.status && S.status.run_id === run.id && !FINAL.has(run.state)) return S.status.rig_time;
  return S.runs.rigTimes.get(run.id);
}

// A run's rig time: the rig clock from its first stored sample to its last (the API keeps no
// per-run total; the clock of a run measured across a simulator restart is not comparable).
async function loadRigTime(run) {
  if (run.samples < 1 || S.runs.rigTimes.has(run.id)) return;
  const first = await api(`/v1/runs/${run.id}/samples?limit=1`);
  const last = run.cursor >= 2 ? await api(`/v1/runs/${run.id}/samples?limit=1&after=${run.cursor - 2}`) : first;
  if (!first.ok || !last.ok || !first.data.samples.length || !last.data.samples.length) return;
  const t = last.data.samples[0].rig_time - first.data.samples[0].rig_time;
  if (FINAL.has(run.state)) S.runs.rigTimes.set(run.id, t >= 0 ? t : NaN);
  else S.runs.rigTimes.delete(run.id);
  return t;
}

function renderRuns() {
  const body = $('runs').tBodies[0];
  body.replaceChildren();
  for (const run of S.runs.rows) {
    const tr = el('tr');
    tr.dataset.run = run.id;
    if (S.open && S.open.id === run.id) tr.classList.add('open');
    tr.append(el('td', run.id), el('td', run.plan_name, 'plan'), el('td', run.state, `state-${run.state}`),
              el('td', `${run.samples}/${run.points}`, 'points'), el('td', duration(runRigTime(run)), 'rig-time'),
              el('td', duration(run.estimated_rig_time)));
    tr.title = run.reason || '';
    tr.addEventListener('click', () => { location.hash = `run=${run.id}`; });
    body.append(tr);
    if (runRigTime(run) === undefined && run.samples > 0) {
      loadRigTime(run).then((t) => {
        if (t !== undefined) tr.querySelector('.rig-time').textContent = duration(t);
      }).catch(() => {});
    }
  }
  const rows = S.runs.rows;
  $('runs-page').textContent = rows.length ? `runs ${rows[0].id} to ${rows[rows.length - 1].id}` : 'no runs yet';
  $('runs-next').disabled = S.runs.next === null;
  $('runs-prev').disabled = S.runs.after === null;
  $('runs-first').disabled = S.runs.after === null;
  $('runs-last').disabled = S.runs.next === null;
}

let runsRefresh = null;
function updateRunRow(e) {
  if (!e.run_id) return;
  const run = S.runs.rows.find((r) => r.id === e.run_id);
  if (run && e.kind === 'point' && e.data) {
    run.samples = e.data.done;
    run.cursor = e.data.done;
    const tr = $('runs').querySelector(`tr[data-run="${run.id}"]`);
    if (tr) {
      tr.querySelector('.points').textContent = `${run.samples}/${run.points}`;
      if (S.status && S.status.run_id === run.id) tr.querySelector('.rig-time').textContent = duration(e.data.rig_time);
    }
    return;
  }
  if (e.kind !== 'state' && e.kind !== 'estop') return;
  // A new run or a change of state: read the page again (a new run lands on the last page).
  if (runsRefresh) return;
  runsRefresh = setTimeout(() => {
    runsRefresh = null;
    const known = S.runs.rows.some((r) => r.id === e.run_id);
    const p = known || S.runs.next !== null ? showRuns(S.runs.after) : showLatestRuns();
    p.catch(() => {});
  }, 200);
}

// ---------------------------------------------------------------- plan submission

async function checkPlan() {
  const file = $('plan-file').files[0];
  const out = $('plan-result');
  S.checkedPlan = null;
  renderControls();
  out.replaceChildren();
  if (!file) {
    out.textContent = 'choose a plan file (.toml) first';
    return;
  }
  const text = await file.text();
  const r = await api('/v1/runs', { method: 'POST', auth: true, json: { plan_toml: text, plan_name: file.name, dry_run: true } });
  if (!r.ok) {
    out.append(el('span', `${file.name} refused:`, 'refused'), el('pre', errorText(r), 'message refused'));
    return;
  }
  const p = r.data.plan;
  out.append(el('span', `${file.name}: the rig can run it.`, 'accepted'));
  const list = el('ul');
  list.id = 'plan-estimate';
  list.append(el('li', `${p.points} points (${p.masked} masked by the geometry, ${p.dropped_by_symmetry} left out by symmetry)`),
              el('li', `estimated rig time ${duration(p.estimated_rig_time)}: motion ${duration(p.motion)}, settle ` +
                       `${duration(p.settle)}, integration ${duration(p.integration)}, references ${duration(p.references)}`));
  out.append(list);
  S.checkedPlan = { text, name: file.name };
  renderControls();
}

async function queuePlan() {
  const plan = S.checkedPlan;
  if (!plan) return;
  const out = $('plan-result');
  const r = await api('/v1/runs', { method: 'POST', auth: true, json: { plan_toml: plan.text, plan_name: plan.name } });
  S.checkedPlan = null;
  renderControls();
  if (!r.ok) {
    out.append(el('pre', `not queued: ${errorText(r)}`, 'message refused'));
    return;
  }
  out.append(el('p', `queued as run ${r.data.id}`, 'accepted'));
  location.hash = `run=${r.data.id}`;
  showLatestRuns().catch(() => {});
}

// ---------------------------------------------------------------- one run

function newOpenRun(id) {
  return { id, run: null, samples: [], lastPoint: -1, events: [], lastRunEventId: 0, fits: [], fitId: null,
           curve: null, side: null, progress: null, plot: null, loadingSamples: false, samplesAgain: false };
}

async function openRun(id) {
  if (S.open && S.open.id === id) return;
  if (S.open && S.open.plot) S.open.plot.destroy();
  const o = newOpenRun(id);
  S.open = o;
  S.stats.plotted = 0;
  S.stats.samples = 0;
  S.stats.plottedAt = {};
  $('run-panel').hidden = false;
  $('events').replaceChildren();
  $('fit-table').hidden = true;
  $('fit-result').textContent = '';
  $('fit-goodness').textContent = '';
  $('command-result').textContent = '';
  $('plot-hover').textContent = '';
  renderRuns();
  await catchUp(o);
}

// Everything of the open run the page does not have yet (also after a reconnect).
async function catchUp(o) {
  await refreshRun(o);
  if (S.open !== o || !o.run) return;
  await Promise.all([loadSamples(o), loadEvents(o), loadFits(o)]);
}

async function refreshRun(o) {
  const r = await api(`/v1/runs/${o.id}`);
  if (S.open !== o) return;
  if (!r.ok) {
    $('run-title').textContent = `run ${o.id}`;
    $('run-summary').textContent = errorText(r);
    o.run = null;
    return;
  }
  o.run = r.data;
  const row = S.runs.rows.find((x) => x.id === o.id);
  if (row) Object.assign(row, { state: o.run.state, reason: o.run.reason, samples: o.run.samples, cursor: o.run.cursor });
  renderRunHead(o);
  renderControls();
}

function renderRunHead(o) {
  const run = o.run;
  $('run-title').textContent = `run ${run.id}: ${run.plan_name}`;
  const summary = $('run-summary');
  summary.replaceChildren(el('span', run.state, `state-${run.state}`),
      el('span', ` - ${run.samples} of ${run.points} points stored, estimate ${duration(run.estimated_rig_time)}, submitted ${clock(run.created_at)}`));
  if (run.reason) summary.append(el('span', ` - ${run.reason}`, run.state === 'completed' ? '' : 'refused'));
  renderProgress(o);
  renderResume(o);
}

function renderProgress(o) {
  if (!o.run) return;
  const st = S.status;
  const live = st && st.run_id === o.id && !FINAL.has(o.run.state);
  // The newest of the status and the last point event (the status is read after the event, and
  // may be older than it): points only ever get stored, so the larger count is the current one.
  const p = o.progress;
  const fresher = live && p && p.done > st.points_done;
  const done = Math.max(live ? st.points_done : 0, o.run.samples, p ? p.done : 0);
  const total = live ? st.points_total || o.run.points : o.run.points;
  const bar = $('progress');
  bar.max = Math.max(total, 1);
  bar.value = done;
  let text = `${done} of ${total} points`;
  if (live) {
    const rigTime = fresher ? p.rig_time : st.rig_time;
    const left = fresher || (p && p.done === st.points_done) ? p.estimated_left : st.estimated_left;
    text += `; rig time ${duration(rigTime)} since goniod took the run, about ${duration(left)} left (${st.state})`;
  }
  $('progress-text').textContent = text;
}

// The newest sample: which point, where the axes read back, on which detector range.
function renderLive(o) {
  const s = o.samples[o.samples.length - 1];
  if (!s) {
    $('live-point').textContent = '-';
    $('live-axes').textContent = '-';
    $('live-detector').textContent = '-';
    return;
  }
  $('live-point').textContent = `point ${s.point} (of ${o.run ? o.run.points : '?'}): theta_i ${planned(s.theta_i)} deg, ` +
      `theta_o ${planned(s.theta_o)} deg, ${s.side}; BSDF ${number(s.bsdf)} +- ${number(s.bsdf_sigma, 2)} 1/sr` +
      (s.flag_names && s.flag_names.length ? ` [${s.flag_names.join(', ')}]` : '');
  $('live-axes').textContent = Object.entries(s.readback || {}).map(([axis, deg]) => `${axis} ${angle(deg)}`).join(', ') +
      ` (encoder read-back; largest error ${angle(s.position_error)})`;
  const ranges = S.rig && S.rig.detector ? S.rig.detector.ranges : [];
  const full = ranges[s.range];
  $('live-detector').textContent = `range ${s.range}${full !== undefined ? ` (full scale ${number(full, 2)} A)` : ''}, ` +
      `gain ${s.gain}, signal ${number(s.raw_signal)} A, ${s.repeats} reading${s.repeats === 1 ? '' : 's'}`;
}

// Resumes after goniod restarted: goniod says "resuming at point N" when it picks up a run that
// was still running; the state event before it tells a clean stop ("goniod stopping") from a
// crash (none) and from an operator's resume (transition "resume").
function renderResume(o) {
  const box = $('run-resume');
  let text = '';
  let previous = null;
  for (const e of o.events) {
    if (e.run_id !== o.id || e.kind !== 'state') continue;
    const m = /^resuming at point (\d+)/.exec(e.message);
    if (m && !(previous && previous.data && previous.data.transition === 'resume')) {
      const clean = previous && previous.message.startsWith('goniod stopping');
      text = `goniod restarted at ${clock(e.at)} and resumed this run at point ${m[1]}, its cursor: ` +
          (clean ? 'goniod had stopped cleanly.' : 'goniod had stopped without a clean shutdown (a crash), so the ' +
           'point that was being measured is measured again; nothing stored was lost.');
    }
    previous = e;
  }
  box.hidden = !text;
  box.textContent = text;
}

async function loadSamples(o) {
  if (o.loadingSamples) {
    o.samplesAgain = true;  // one more read when this one ends: no point is missed
    return;
  }
  o.loadingSamples = true;
  try {
    do {
      o.samplesAgain = false;
      const rows = await allPages(`/v1/runs/${o.id}/samples`, 'samples', 10000, o.lastPoint >= 0 ? o.lastPoint : null);
      if (S.open !== o) return;
      if (rows.length) {
        o.samples.push(...rows);
        o.lastPoint = rows[rows.length - 1].point;
        drawPlot(o, rows);
        renderLive(o);
        renderDownloads(o);
        renderFitChoices(o);
        renderControls();
      }
    } while (o.samplesAgain);
  } finally {
    o.loadingSamples = false;
  }
}

async function loadEvents(o) {
  const rows = await allPages(`/v1/runs/${o.id}/events`, 'events', 10000, o.lastRunEventId || null);
  if (S.open !== o) return;
  for (const e of rows) {
    if (e.id <= o.lastRunEventId) continue;
    o.events.push(e);
    o.lastRunEventId = e.id;
  }
  o.events.sort((a, b) => (a.id || Infinity) - (b.id || Infinity));
  renderEvents(o);
  renderResume(o);
}

function eventClass(e) {
  if (e.kind === 'estop') return 'estop';
  if (e.kind === 'fault') return 'fault';
  const state = e.data && e.data.state;
  if (e.kind === 'state' && (state === 'paused' || state === 'suspended' || state === 'failed' || state === 'aborted' ||
      /^suspended|^goniod stopping|^resuming/.test(e.message))) return 'held';
  if (e.kind === 'point') return 'point';
  return '';
}

function renderEvents(o) {
  const showPoints = $('show-points').checked;
  const list = $('events');
  list.replaceChildren();
  const shown = o.events.filter((e) => showPoints || e.kind !== 'point').slice(-MAX_LOG).reverse();
  for (const e of shown) {
    const li = el('li', null, eventClass(e));
    li.append(el('span', clock(e.at), 'at'), el('span', e.kind, 'kind'), el('span', e.message));
    const reason = e.data && (e.data.reason || e.data.error || e.data.store_error);
    if (reason && !e.message.includes(reason)) li.append(el('span', ` - ${reason}`));
    list.append(li);
  }
  const points = o.events.filter((e) => e.kind === 'point').length;
  if (!showPoints && points) list.append(el('li', `${points} stored points not listed (tick "show every stored point")`, 'point'));
  renderResume(o);
}

// ---------------------------------------------------------------- plot

function sidesOf(o) {
  const sides = new Set(o.samples.filter((s) => !s.masked).map((s) => s.side));
  return ['transmission', 'reflection'].filter((s) => sides.has(s));
}

function drawPlot(o, fresh) {
  const sides = sidesOf(o);
  if (!o.side || !sides.includes(o.side)) o.side = sides[0] || 'transmission';
  const select = $('plot-side');
  if (select.options.length !== sides.length) {
    select.replaceChildren(...sides.map((s) => { const opt = el('option', s); opt.value = s; return opt; }));
  }
  select.value = o.side;
  if (!o.plot) o.plot = makePlot($('plot'), $('plot-legend'), $('plot-hover'), S.stats);
  const sampleIndex = S.rig && S.rig.sample ? S.rig.sample.index : 1.5;
  const drawn = o.plot.draw(o.samples, o.side, o.curve, sampleIndex);
  S.stats.samples = o.samples.length;
  const now = Date.now();
  for (const s of fresh || []) S.stats.plottedAt[s.point] = now;
  const masked = o.samples.filter((s) => s.masked).length;
  const other = o.samples.filter((s) => !s.masked && s.side !== o.side).length;
  let text = `${drawn.points} of ${o.samples.length} stored samples plotted`;
  const notes = [];
  if (masked) notes.push(`${masked} masked by the geometry`);
  if (other) notes.push(`${other} on the other side`);
  if (drawn.nonPositive) notes.push(`${drawn.nonPositive} at or below zero (noise), which a log axis cannot show`);
  if (drawn.belowFloor) notes.push(`${drawn.belowFloor} below the noise floor, drawn hollow`);
  if (notes.length) text += ` (${notes.join('; ')})`;
  if (o.curve) text += `; the line is fit ${o.curve.fit_id}'s ${o.curve.model} model, alpha ${number(o.curve.alpha)} (${o.curve.aperture})`;
  $('plot-count').textContent = text;
}

// ---------------------------------------------------------------- fits

function renderFitChoices(o) {
  const incidences = [...new Set(o.samples.filter((s) => !s.masked).map((s) => s.theta_i))].sort((a, b) => a - b);
  const select = $('fit-incidence');
  const want = ['all', ...incidences.map(String)];
  if ([...select.options].map((x) => x.value).join() === want.join()) return;
  const keep = select.value;
  select.replaceChildren(...want.map((v) => {
    const opt = el('option', v === 'all' ? 'every incidence' : `${planned(v)} deg`);  // the value: as stored
    opt.value = v;
    return opt;
  }));
  // Normal incidence (the paper's protocol) until the operator picks another.
  const chosen = select.dataset.chosen === 'yes' && want.includes(keep);
  select.value = chosen ? keep : (incidences.includes(0) ? '0' : want[want.length > 1 ? 1 : 0]);
}

async function startFit() {
  const o = S.open;
  if (!o) return;
  const models = ['ggx', 'beckmann', 'phong'].filter((m) => $(`fit-${m}`).checked);
  const out = $('fit-result');
  if (!models.length) {
    out.textContent = 'tick at least one model';
    return;
  }
  const incidence = $('fit-incidence').value;
  const body = { models };
  if (incidence === 'all') body.selection = 'all';
  else body.incidence = Number(incidence);
  out.className = 'small';
  out.textContent = `fitting ${models.join(', ')}...`;
  const r = await api(`/v1/runs/${o.id}/fits`, { method: 'POST', auth: true, json: body });
  if (S.open !== o) return;
  if (r.status === 202) {
    out.textContent = `fit queued (job ${r.data.job}): it shows here when it is done`;
    return;
  }
  if (!r.ok) {
    out.className = 'small refused';
    out.textContent = `fit refused: ${errorText(r)}`;
    return;
  }
  out.className = 'small accepted';
  out.textContent = `fit ${r.data.id} done`;
  o.fitId = r.data.id;
  await loadFits(o);
}

async function loadFits(o) {
  const r = await api(`/v1/runs/${o.id}/fits`);
  if (!r.ok || S.open !== o) return;
  o.fits = r.data.fits;
  const choice = $('fit-choice');
  choice.hidden = o.fits.length < 2;
  choice.replaceChildren(...o.fits.map((f) => {
    const opt = el('option', `fit ${f.id} (${clock(f.created_at)})`);
    opt.value = f.id;
    return opt;
  }));
  if (!o.fits.length) return;
  if (!o.fits.some((f) => f.id === o.fitId)) o.fitId = o.fits[o.fits.length - 1].id;
  choice.value = String(o.fitId);
  await showFit(o);
}

async function showFit(o) {
  const fit = o.fits.find((f) => f.id === o.fitId);
  const table = $('fit-table');
  const body = table.tBodies[0];
  body.replaceChildren();
  if (!fit || !fit.report) return;
  const report = fit.report;
  table.hidden = false;
  for (const f of report.fits) {
    const tr = el('tr');
    const best = report.best === f.model;
    tr.append(el('td', (best ? '* ' : '') + f.model, best ? 'best' : ''));
    if (!f.ok) {
      const td = el('td', `refused: ${f.refusal}`, 'no');
      td.colSpan = 4;
      tr.append(td);
    } else {
      tr.append(el('td', `${number(f.alpha)} +- ${number(f.alpha_sigma, 2)}${f.sigma_method ? ` (${f.sigma_method})` : ''}`),
                el('td', `${number(f.robust_reduced_chi2, 3)} (bound ${number(f.reduced_chi2_bound, 3)})`),
                el('td', f.describes_data ? 'yes' : 'no', f.describes_data ? 'yes' : 'no'),
                el('td', number(f.aic, 5)));
      tr.title = f.goodness || '';
    }
    body.append(tr);
  }
  const verdict = report.any_describes_data ? 'A model describes the data.' : 'No model describes the data within their uncertainties.';
  $('fit-goodness').textContent = `fit ${fit.id}: ${verdict} ${report.goodness || ''} ${report.comparison || ''}`.trim();
  // The best model's curve, evaluated by goniod (analysis) along the run's theta_o.
  o.curve = null;
  if (report.best) {
    const c = await api(`/v1/runs/${o.id}/fits/${fit.id}/curve`);
    if (S.open !== o) return;
    if (c.ok) o.curve = c.data;
  }
  drawPlot(o, []);
}

// ---------------------------------------------------------------- downloads

function renderDownloads(o) {
  const list = $('downloads');
  const links = [];
  const base = `/v1/runs/${o.id}`;
  const sides = sidesOf(o);
  links.push(['CSV (every sample)', `${base}/export?format=csv`]);
  for (const side of sides) links.push([`Zemax tabular BSDF, ${side}`, `${base}/export?format=zemax&side=${side}`]);
  const files = new Map();
  for (const s of o.samples) if (!s.masked) files.set(`${s.side} ${s.theta_i}`, [s.side, s.theta_i]);
  for (const [side, theta] of [...files.values()].sort((a, b) => a[0].localeCompare(b[0]) || a[1] - b[1]))
    links.push([`pab-opto, ${side}, theta_i ${planned(theta)} deg`, `${base}/export?format=pabopto&side=${side}&incidence=${theta}`]);
  for (const side of sides) {
    links.push([`plot, ${side} (SVG)`, `${base}/plot?format=svg&side=${side}`]);
    links.push([`plot, ${side} (PNG)`, `${base}/plot?format=png&side=${side}`]);
  }
  const key = links.map((l) => l[1]).join();
  if (list.dataset.key === key) return;
  list.dataset.key = key;
  list.replaceChildren(...links.map(([text, href]) => {
    const a = el('a', text);
    a.href = href;
    a.download = '';
    const li = el('li');
    li.append(a);
    return li;
  }));
}

// ---------------------------------------------------------------- start

function routeFromHash() {
  const m = /run=(\d+)/.exec(location.hash);
  return m ? Number(m[1]) : null;
}

async function start() {
  const rig = await api('/v1/rig');
  if (rig.ok) {
    S.rig = rig.data;
    $('rig-name').textContent = `${S.rig.rig.name} - sample ${S.rig.sample.name} (n ${S.rig.sample.index})`;
  }
  await loadStatus();
  if (!S.lastEventId && S.status) S.lastEventId = S.status.last_event_id || 0;
  follow();
  renderControls();
  if (S.runs.rows.length) await showRuns(S.runs.after);
  else await showLatestRuns();
  if (!S.stats.readyAt) S.stats.readyAt = performance.now();  // the bench's page load (bench_web.py)
  const wanted = routeFromHash() || (S.status && S.status.run_id) ||
      (S.runs.rows.length ? S.runs.rows[S.runs.rows.length - 1].id : null);
  if (S.open && S.open.id === wanted) await catchUp(S.open);
  else if (wanted) await openRun(wanted);
}

function wire() {
  $('token-form').addEventListener('submit', (ev) => {
    ev.preventDefault();
    const t = $('token-input').value.trim();
    if (!t) return;
    S.token = t;
    sessionStorage.setItem(TOKEN_KEY, t);
    renderToken();
  });
  $('token-forget').addEventListener('click', () => {
    S.token = '';
    sessionStorage.removeItem(TOKEN_KEY);
    renderToken();
  });
  $('estop').addEventListener('click', () => {
    $('estop-result').shownAt = Date.now();
    emergencyStop();
  });
  $('pause').addEventListener('click', () => command('pause'));
  $('resume').addEventListener('click', () => command('resume'));
  $('abort').addEventListener('click', abortClicked);
  $('plan-check').addEventListener('click', () => checkPlan().catch(() => {}));
  $('plan-queue').addEventListener('click', () => queuePlan().catch(() => {}));
  $('plan-file').addEventListener('change', () => { S.checkedPlan = null; $('plan-result').textContent = ''; renderControls(); });
  $('fit-start').addEventListener('click', () => startFit().catch(() => {}));
  $('fit-incidence').addEventListener('change', () => { $('fit-incidence').dataset.chosen = 'yes'; });
  $('fit-choice').addEventListener('change', () => {
    if (!S.open) return;
    S.open.fitId = Number($('fit-choice').value);
    showFit(S.open).catch(() => {});
  });
  $('plot-side').addEventListener('change', () => {
    if (!S.open) return;
    S.open.side = $('plot-side').value;
    drawPlot(S.open, []);
  });
  $('show-points').addEventListener('change', () => { if (S.open) renderEvents(S.open); });
  $('runs-first').addEventListener('click', () => showRuns(null).catch(() => {}));
  $('runs-next').addEventListener('click', () => { if (S.runs.next !== null) showRuns(S.runs.next).catch(() => {}); });
  $('runs-prev').addEventListener('click', () => showPreviousRuns().catch(() => {}));
  $('runs-last').addEventListener('click', () => showLatestRuns().catch(() => {}));
  window.addEventListener('hashchange', () => {
    const id = routeFromHash();
    if (id) openRun(id).catch(() => {});
  });
  // A slow heartbeat besides the events: the status of a quiet rig, and goniod's absence.
  setInterval(() => { if (S.online) loadStatus().catch(() => {}); }, 5000);
}

wire();
renderToken();
start().catch(() => {});
