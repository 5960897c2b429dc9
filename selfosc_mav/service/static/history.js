// History of runs with their downloads, the backups with Restore (after a confirmation), and the page's start.
"use strict";

async function refreshHistory() {
  const [runs, backups] = await Promise.all([api("GET", "api/runs"), api("GET", "api/backups")]);
  if (backups.ok) {
    state.backups = backups.data;
    renderBackups();
  }
  if (!runs.ok) return;
  const body = $("history-table").tBodies[0];
  const rows = runs.data.map((run, i) => {
    const downloads = el("td", { class: "downloads" });
    if (i < MAX_DETAIL_FETCHES && TERMINAL.has(run.state)) {
      api("GET", `api/runs/${encodeURIComponent(run.id)}`).then((r) => {
        if (!r.ok) return;
        downloads.replaceChildren(...(r.data.files || []).map((f) =>
          el("a", { href: f.url, download: f.name, title: f.name }, fileLabel(f))));
      });
    }
    return el("tr", { "data-run": run.id },
      el("td", {}, run.started_utc || "—"), el("td", {}, run.axis), el("td", { class: `state-${run.state}` }, run.state),
      el("td", {}, run.summary || (run.exit != null ? `${run.exit}${run.exit_code != null ? ` (exit ${run.exit_code})` : ""}` : "")), downloads,
      el("td", {}, el("button", { type: "button", class: "small", onclick: () => showRun(run.id) }, "View")));
  });
  body.replaceChildren(...rows);
}

function fileLabel(file) {
  const ext = (file.name.match(/\.([a-z0-9]+)$/i) || [, file.kind])[1];
  return ext ? ext.toUpperCase() : file.name;
}

async function showRun(id) {
  const r = await api("GET", `api/runs/${encodeURIComponent(id)}`);
  if (r.ok) {
    renderResult(r.data);
    $("result-panel").scrollIntoView({ block: "start" });
  }
}

function renderBackups() {
  const rows = state.backups.map((b) => el("tr", { "data-backup": b.name },
    el("td", {}, el("code", {}, b.name)), el("td", {}, b.axis || "—"), el("td", {}, b.created_utc || "—"),
    el("td", {}, typeof b.params === "number" ? b.params : Object.keys(b.params || {}).length),
    el("td", {}, el("button", { type: "button", class: "small restore", onclick: () => askRestore(b) }, "Restore…"))));
  $("backup-table").tBodies[0].replaceChildren(...rows);
}

async function askRestore(backup) {
  const dialog = $("restore-dialog");
  $("restore-name").textContent = backup.name;
  const facts = [backup.vehicle, backup.dialect && `dialect ${backup.dialect}`, backup.made_for].filter(Boolean);
  $("restore-facts").textContent = facts.join(" · ");
  const body = $("restore-params").tBodies[0];
  body.replaceChildren(el("tr", {}, el("td", {}, "reading the backup…")));
  dialog.returnValue = "";
  dialog.onclose = () => { if (dialog.returnValue === "confirm") restore(backup.name); };
  dialog.showModal();
  const values = await backupValues(backup.name, []);
  const entries = Object.entries(values);
  body.replaceChildren(...(entries.length ? entries.map(([k, v]) => el("tr", {}, el("td", {}, k), el("td", {}, fmt(v))))
    : [el("tr", {}, el("td", {}, "(the values could not be read here; the service checks the file before writing)"))]));
}

async function restore(name) {
  const message = $("restore-message");
  message.textContent = `Restoring ${name}…`;
  message.dataset.state = "neutral";
  const r = await api("POST", "api/restore", { backup: name, confirm: true });
  message.textContent = r.ok ? `Restored ${name}: the vehicle has these parameters again.`
    : `Restore of ${name} refused (HTTP ${r.status}): ${(r.data && r.data.error) || "no reason given"}`;
  message.dataset.state = r.ok ? "good" : "bad";
  refreshHistory();
  refreshStatus();
}

function init() {
  $("tune-form").addEventListener("submit", startRun);
  $("opt-arm").addEventListener("change", updateStartButton);
  $("stop-button").addEventListener("click", stopRun);
  document.addEventListener("keydown", (ev) => {
    // Esc stops a run from anywhere on the page (not while the restore dialog uses Esc to cancel).
    if (ev.key === "Escape" && state.run && !TERMINAL.has(state.run.state) && !$("restore-dialog").open) {
      ev.preventDefault();
      stopRun();
    }
  });
  refreshStatus();
  refreshHistory();
  setInterval(refreshStatus, STATUS_PERIOD_MS);
}

init();
