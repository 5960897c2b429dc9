// selfosc-mav web page: status, tune, live view, result, history, restore. Plain JS, no build step, no CDN.
// The API it speaks is README "Web page (selfosc-mav serve)"; every POST carries the page's token.
// Every URL (API, event stream, files, static/) is relative to the page, never /api/...: behind BlueOS's proxy
// the page is http://vehicle/extensionv2/selfoscmav/ and /api would be BlueOS's own (test_proxy_prefix.py).
"use strict";

const TOKEN = document.querySelector('meta[name="selfosc-token"]').content;
const TERMINAL = new Set(["done", "failed", "stopped"]);
const STATUS_PERIOD_MS = 1000;
const MAX_DETAIL_FETCHES = 25; // history rows whose files are listed

const AXES = {
  yaw: { name: "heading", scale: 180 / Math.PI, unit: "°" },
  depth: { name: "depth", scale: 1, unit: " m" },
};

const state = {
  status: null, // last /api/status, null while unreachable
  run: null, // the run shown live: {id, axis, state, series: Map(experiment → {t, x, u}), source}
  backups: [],
  drawPending: false,
};

const $ = (id) => document.getElementById(id);

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "class") node.className = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value);
  }
  for (const child of children.flat(Infinity)) {
    if (child !== null && child !== undefined) node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

function fmt(value, digits = 4) {
  if (value === null || value === undefined || Number.isNaN(value)) return "—";
  if (typeof value !== "number") return String(value);
  if (value === 0) return "0";
  const abs = Math.abs(value);
  return abs >= 1e4 || abs < 1e-3 ? value.toExponential(digits - 1) : String(Number(value.toPrecision(digits)));
}

function axisValue(axis, si, digits = 3) {
  const a = AXES[axis] || AXES.depth;
  return si === null || si === undefined ? "—" : `${fmt(si * a.scale, digits)}${a.unit}`;
}

async function api(method, path, body) {
  const init = { method, headers: {}, cache: "no-store" };
  if (method !== "GET") {
    init.headers["X-Selfosc-Token"] = TOKEN;
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body ?? {});
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (err) {
    return { ok: false, status: 0, data: { error: `service unreachable (${err.message})` } };
  }
  let data = null;
  try {
    data = await response.json();
  } catch {
    data = { error: `HTTP ${response.status} with no JSON body` };
  }
  return { ok: response.ok, status: response.status, data };
}

// -- status bar and the Start button ---------------------------------------------------------------------

function chip(id, text, kind) {
  const node = $(id);
  node.textContent = text;
  node.dataset.state = kind;
}

function renderStatus() {
  const s = state.status;
  if (!s) {
    chip("st-link", "service unreachable", "bad");
    updateStartButton();
    return;
  }
  const link = s.link || {};
  const vehicle = s.vehicle || {};
  const age = link.last_heartbeat_age_s;
  const linkText = link.connected
    ? `link up${age !== null && age !== undefined ? ` (heartbeat ${fmt(age, 2)} s ago)` : ""}`
    : "link DOWN";
  chip("st-link", `${linkText} · reconnects ${link.reconnects ?? 0}`, link.connected ? "good" : "bad");
  $("st-link").title = `MAVLink connection ${link.url || ""}`;
  chip("st-armed", vehicle.armed ? "ARMED" : "disarmed", vehicle.armed ? "warn" : "neutral");
  chip("st-mode", `mode ${modeName(vehicle.mode)}`, "neutral");
  chip("st-heading", `heading ${vehicle.heading_deg == null ? "—" : fmt(vehicle.heading_deg, 4) + "°"}`, "neutral");
  chip("st-depth", `depth ${vehicle.depth_m == null ? "—" : fmt(vehicle.depth_m, 3) + " m"}`, "neutral");
  const rates = Object.entries(vehicle.telemetry_hz || {}).map(([msg, hz]) => `${msg} ${fmt(hz, 4)} Hz`);
  chip("st-rate", rates.length ? rates.join(" · ") : "telemetry —", rates.length ? "neutral" : "warn");
  chip("st-dialect", `dialect ${vehicle.dialect ?? "—"}`, "neutral");
  const gains = Object.entries(vehicle.gains || {}).map(([k, v]) => `${k} = ${fmt(v)}`);
  $("st-dialect").title = gains.length ? `current gains:\n${gains.join("\n")}` : "parameter dialect";
  updateStartButton();
}

// ArduSub's custom modes (ArduSub/mode.h), for a service that reports the number.
const ARDUSUB_MODES = { 0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 7: "CIRCLE", 9: "SURFACE",
  16: "POSHOLD", 19: "MANUAL", 20: "MOTOR_DETECT", 21: "SURFTRAK" };

function modeName(mode) {
  if (mode === null || mode === undefined) return "—";
  return typeof mode === "number" ? ARDUSUB_MODES[mode] || String(mode) : String(mode);
}

function startBlockedReason() {
  const s = state.status;
  if (!s) return "the service does not answer";
  if (s.run && !TERMINAL.has(s.run.state)) return `a run is going (run ${s.run.id}, ${s.run.state}): stop it or wait`;
  if (state.run && !TERMINAL.has(state.run.state)) return `a run is going (run ${state.run.id})`;
  if (!s.link || !s.link.connected) {
    return `no vehicle: the MAVLink link is down${s.link && s.link.error ? ` (${s.link.error})` : ""}`;
  }
  if (s.vehicle && s.vehicle.armed === false && !$("opt-arm").checked) {
    return "the vehicle is disarmed: arm it, or tick “Arm if disarmed”";
  }
  return "";
}

function updateStartButton() {
  const reason = startBlockedReason();
  $("start-button").disabled = reason !== "";
  $("start-reason").textContent = reason ? `Start is off: ${reason}.` : "Ready.";
}

async function refreshStatus() {
  const r = await api("GET", "api/status");
  state.status = r.ok ? r.data : null;
  renderStatus();
  const current = state.status && state.status.run;
  if (current && !TERMINAL.has(current.state) && (!state.run || state.run.id !== current.id)) {
    attach(current.id, current.axis); // a reload mid-run, or a run started from another browser
  } else if (state.run && !TERMINAL.has(state.run.state) && state.status && !current) {
    syncRun(state.run.id); // the run ended while the event stream was away
  }
}

// -- starting and stopping -------------------------------------------------------------------------------

function numberOption(id) {
  const text = $(id).value.trim();
  return text === "" ? undefined : Number(text);
}

function collectOptions() {
  const options = {
    dry_run: $("opt-dry-run").checked,
    verify: $("opt-verify").checked,
    arm: $("opt-arm").checked,
    revert_on_fail: $("opt-revert-on-fail").checked,
    force: $("opt-force").checked,
    omega0: numberOption("opt-omega0"),
    model_function: $("opt-model-function").value || undefined,
    dialect: $("opt-dialect").value || undefined,
    verify_step: numberOption("opt-verify-step"),
    nise_threshold: numberOption("opt-nise-threshold"),
  };
  for (const key of Object.keys(options)) if (options[key] === undefined) delete options[key];
  return options;
}

async function startRun(event) {
  event.preventDefault();
  const axis = document.querySelector('input[name="axis"]:checked').value;
  const error = $("start-error");
  error.hidden = true;
  const options = collectOptions();
  if (options.force && !options.dry_run && !window.confirm(
    "Force writes the design even if the stability check rejects it. Start anyway?")) return;
  $("start-button").disabled = true;
  const r = await api("POST", "api/runs", { axis, options });
  if (r.status === 202 && r.data && r.data.id) {
    attach(r.data.id, axis);
  } else {
    error.textContent = `Not started (HTTP ${r.status}): ${(r.data && r.data.error) || "no reason given"}`;
    error.hidden = false;
  }
  refreshStatus();
}

async function stopRun() {
  $("live-conn").textContent = "Stop asked: releasing the override…";
  const r = await api("POST", "api/runs/current/stop");
  $("live-conn").textContent = r.ok
    ? r.data.stopped ? "Stopped: the override is released." : "Nothing was running."
    : `Stop failed (HTTP ${r.status}): ${r.data.error} — use the ground station or Ctrl-C.`;
  if (state.run) syncRun(state.run.id);
}

// -- live view -------------------------------------------------------------------------------------------

function attach(id, axis) {
  if (state.run && state.run.source) state.run.source.close();
  state.run = { id, axis: axis || "yaw", state: "starting", series: new Map(), source: null, retry: null };
  $("live-panel").hidden = false;
  $("result-panel").hidden = true;
  $("live-id").textContent = id;
  $("live-axis").textContent = AXES[state.run.axis] ? AXES[state.run.axis].name : state.run.axis;
  $("live-log").replaceChildren();
  for (const key of ["pg-phase", "pg-experiment", "pg-cycles", "pg-xm", "pg-period", "pg-left"]) $(key).textContent = "—";
  setRunState("starting");
  openStream(id);
  syncRun(id);
}

function setRunState(runState) {
  if (!state.run) return;
  state.run.state = runState;
  $("live-state").textContent = runState;
  $("live-state").dataset.state = runState;
  $("stop-button").hidden = TERMINAL.has(runState);
  $("live-panel").dataset.running = TERMINAL.has(runState) ? "no" : "yes";
  updateStartButton();
}

function openStream(id) {
  const run = state.run;
  const source = new EventSource(`api/runs/${encodeURIComponent(id)}/events`);
  run.source = source;
  const mine = () => state.run === run && run.source === source;
  source.addEventListener("open", () => {
    if (!mine()) return;
    $("live-conn").textContent = "";
    syncRun(id); // the state may have moved on while the stream was away
  });
  source.addEventListener("error", () => {
    if (!mine() || TERMINAL.has(run.state)) return;
    $("live-conn").textContent = "Live stream lost — reconnecting (the run goes on on the vehicle)…";
    if (source.readyState === EventSource.CLOSED) {
      // The browser gave up (an HTTP error, not a dropped connection): try again ourselves.
      clearTimeout(run.retry);
      run.retry = setTimeout(() => { if (mine() && !run.finished) { syncRun(id); openStream(id); } }, 2000);
    }
  });
  const on = (kind, handler) => source.addEventListener(kind, (ev) => {
    if (!mine()) return;
    let data;
    try { data = JSON.parse(ev.data); } catch { return; }
    handler(data);
  });
  on("sample", addSample);
  on("progress", showProgress);
  on("state", (d) => {
    setRunState(d.state);
    // The result event follows the final state; wait for it (its files are saved by then), or fetch anyway.
    if (TERMINAL.has(d.state)) run.finishTimer = setTimeout(() => finish(id), 1500);
  });
  on("log", (d) => addLog(d.level, d.message));
  on("result", (d) => {
    run.result = { id, axis: run.axis, state: d.state || run.state, report: d.report || null, files: [],
      notes: d.notes || (d.report && d.report.notes) || [], error: d.error || null,
      verdict: d.verdict ?? null, exit_code: d.exit_code ?? null, exit: d.exit ?? null };
    renderResult(run.result);
    finish(id);
  });
}

// Samples and progress come in display units (heading in degrees, depth in metres, as the CLI's progress line);
// experiment null marks the samples after the relay experiments (the verification step).
function addSample(s) {
  const run = state.run;
  const key = s.experiment == null ? "verification" : s.experiment;
  if (!run.series.has(key)) run.series.set(key, { t: [], x: [], u: [] });
  const series = run.series.get(key);
  // A reconnected stream may replay what was already drawn: keep time increasing within an experiment.
  if (series.t.length && s.t <= series.t[series.t.length - 1]) return;
  series.t.push(s.t);
  series.x.push(s.x == null ? NaN : s.x);
  series.u.push(s.u == null ? NaN : s.u);
  run.lastExperiment = key;
  scheduleDraw();
}

function showProgress(p) {
  const unit = p.unit ?? (AXES[state.run.axis] || AXES.depth).unit.trim();
  $("pg-phase").textContent = p.phase ?? "—";
  $("pg-experiment").textContent = p.experiment == null ? "—"
    : p.experiments ? `${p.experiment} of ${p.experiments}` : String(p.experiment);
  $("pg-cycles").textContent = p.cycles ?? "—";
  $("pg-xm").textContent = p.x_m == null ? "—" : `${fmt(p.x_m, 3)}${unit === "m" ? " m" : unit}`;
  $("pg-period").textContent = p.period_s == null ? "—" : `${fmt(p.period_s, 3)} s`;
  $("pg-left").textContent = p.time_left_s == null ? "—" : `${fmt(p.time_left_s, 3)} s`;
}

function addLog(level, message) {
  const list = $("live-log");
  const lower = String(level || "info").toLowerCase();
  list.append(el("li", { class: `log-${lower}` }, `${lower}: ${message}`));
  while (list.children.length > 200) list.firstChild.remove();
  list.scrollTop = list.scrollHeight;
}

function scheduleDraw() {
  if (state.drawPending) return;
  state.drawPending = true;
  requestAnimationFrame(() => {
    state.drawPending = false;
    const run = state.run;
    if (!run) return;
    const series = run.series.get(run.lastExperiment);
    if (!series) return;
    const a = AXES[run.axis] || AXES.depth;
    const title = run.lastExperiment === "verification" ? "verification step" : `experiment ${run.lastExperiment}`;
    drawPlot($("live-plot"), series.t, [
      { y: series.x, color: "#0b63c5", label: `${a.name} [${a.unit.trim()}]`, side: "left" },
      { y: series.u, color: "#d9480f", label: "command u", side: "right", step: true },
    ], `${title}: t [s]`);
  });
}

async function syncRun(id) {
  const r = await api("GET", `api/runs/${encodeURIComponent(id)}`);
  if (!state.run || state.run.id !== id) return;
  if (r.status === 404) { // the service no longer knows the run (another out folder, files removed): let go
    state.run.finished = true;
    if (state.run.source) state.run.source.close();
    clearTimeout(state.run.retry);
    setRunState("failed");
    $("live-conn").textContent = `The service no longer knows run ${id}: ${r.data.error}`;
    return;
  }
  if (!r.ok) return;
  if (r.data.axis) state.run.axis = r.data.axis;
  setRunState(r.data.state);
  if (TERMINAL.has(r.data.state)) finish(id);
}

// The run ended: stop listening, show the result with its files (the detail the service saved; the result
// event's copy where the detail has no report yet), refresh the history.
async function finish(id) {
  const run = state.run;
  if (!run || run.id !== id || run.finished) return;
  run.finished = true;
  if (run.source) run.source.close();
  clearTimeout(run.retry);
  clearTimeout(run.finishTimer);
  const r = await api("GET", `api/runs/${encodeURIComponent(id)}`);
  const detail = r.ok ? r.data : null;
  if (detail && (detail.report || !run.result)) renderResult(detail);
  else if (run.result) renderResult({ ...run.result, files: (detail && detail.files) || [] });
  $("live-conn").textContent = "";
  refreshHistory();
  refreshStatus();
}
