// The result of a run in a pilot's words: verdict, model, design, parameters old → new, verification, notes.
// Reads a run detail (GET /api/runs/{id}: {id, axis, state, report, files, notes, error}); helpers from app.js.
"use strict";

const STRUCTURE_WORDS = {
  linear: "drag grows in proportion to speed (linear model)",
  nonlinear: "drag grows with the square of speed (quadratic model)",
  affine: "drag has a linear and a quadratic part (affine model)",
};

function baseName(path) {
  return path ? String(path).split(/[\\/]/).pop() : null;
}

// What the CLI's exit code says (README "Exit status"), for the pilot who also runs the command line.
const EXIT_WORDS = { 0: "tuned", 1: "failed", 2: "bad input", 3: "new gains kept", 4: "nothing changed", 130: "stopped" };

function exitNote(detail) {
  const code = detail.exit_code;
  return code == null ? "" : ` (tune-${detail.axis === "depth" ? "depth" : "yaw"} exit ${code}: ${EXIT_WORDS[code] || detail.exit})`;
}

// The verdict is the service's (tune.verdict_of, the CLI's exit code): the page words it, it does not decide it.
function verdict(detail) {
  const [kind, text] = verdictWords(detail);
  return [kind, text + exitNote(detail)];
}

function verdictWords(detail) {
  const r = detail.report;
  if (detail.state === "failed") return ["bad", `The run failed: ${detail.error || "no reason given"}. Nothing more was written.`];
  if (detail.state === "stopped") return ["warn", "Stopped: the override was released; nothing more was written."];
  if (!r) return ["warn", `Run ${detail.state}; no report.`];
  const stable = r.design && r.design.stability ? r.design.stability.stable : true;
  const v = r.verification;
  const nise = v && v.nise != null ? `NISE ${fmt(v.nise * 100, 3)} % (limit ${fmt(v.threshold * 100, 3)} %)` : "";
  const base = v && v.baseline_nise != null ? `; the previous gains scored ${fmt(v.baseline_nise * 100, 3)} %` : "";
  switch (detail.verdict) {
    case "tuned":
      if (!v) return ["good", `New gains written${r.verified ? " and read back correctly" : ""} (no verification step asked).`];
      return ["good", `New gains written and verified: the step followed the model function, ${nise}.`];
    case "kept_short":
      return ["warn", `The new gains missed the verification (${nise}) but did better than the previous ones: they stay${base}.`];
    case "unchanged":
      if (!stable) return ["bad", "The design failed the stability check: nothing was written (Force writes it anyway)."];
      if (v) return ["warn", `The new gains missed the verification (${nise}): the previous gains were put back${base}.`];
      return ["neutral", "Dry run: the vehicle was identified and a controller designed; nothing was written."];
    default:
      return ["warn", `Run ${detail.state}; its report gives no verdict.`];
  }
}

function table(headers, rows) {
  return el("table", { class: "data" },
    el("thead", {}, el("tr", {}, headers.map((h) => el("th", {}, h)))),
    el("tbody", {}, rows.map((row) => el("tr", {}, row.map((c) => el("td", {}, c))))));
}

function modelSection(r, axis) {
  const p = r.identified || {};
  const phys = r.identified_physical;
  const rows = [
    ["inertia α", fmt(p.alpha), phys ? fmt(phys.alpha) : "—"],
    ["linear drag k_x", fmt(p.k_lin), phys ? fmt(phys.k_lin) : "—"],
    ["quadratic drag k_xx", fmt(p.k_quad), phys ? fmt(phys.k_quad) : "—"],
    ["bias δ", fmt(p.delta), phys ? fmt(phys.delta) : "—"],
  ];
  const experiments = (r.experiments || []).map((e, i) => [
    `${i + 1}${i === r.primary_experiment ? " (used)" : ""}`,
    axisValue(axis, e.hysteresis), fmt(e.relay_amplitude, 3), axisValue(axis, e.amplitude),
    e.frequency_rad_s ? `${fmt((2 * Math.PI) / e.frequency_rad_s, 3)} s` : "—",
    `${e.periods_used} in ${fmt(e.duration_s, 3)} s`, e.stop_reason || (e.steady ? "steady" : "—"),
  ]);
  return el("section", { class: "result-block", id: "result-model" },
    el("h3", {}, "What the vehicle is like (identified model)"),
    el("p", {}, `The ${AXES[axis] ? AXES[axis].name : axis}: ${STRUCTURE_WORDS[r.model] || r.model}; `
      + `estimates from the ${r.estimator === "refined" ? "fit of the recorded oscillation" : "describing function"}.`),
    table(["parameter", "command units", phys ? `physical (full scale ${fmt(r.full_scale)})` : "physical"], rows),
    el("h4", {}, "Relay experiments"),
    table(["#", "hysteresis x_a", "relay C", "oscillation X_m", "period", "periods", "stopped by"], experiments));
}

function designSection(r) {
  const d = r.design || {};
  const stab = d.stability || {};
  const model = d.model || {};
  const mapping = r.dialect_mapping;
  return el("section", { class: "result-block", id: "result-design" },
    el("h3", {}, "Controller design"),
    el("p", {}, `I-PD controller whose closed loop follows a ${model.kind || "?"} response with ω0 = ${fmt(model.omega0, 3)} rad/s: `
      + `KI ${fmt(d.KI)}, KP ${fmt(d.KP)}, KD ${fmt(d.KD)}${d.k_nl ? `, k_nl ${fmt(d.k_nl)}` : ""}.`),
    el("p", { class: stab.stable === false ? "bad" : "good", id: "result-stability" },
      stab.stable === false ? `Unstable by condition (${stab.condition}): ${stab.statement}.`
        : `Stable by condition (${stab.condition ?? "—"}): ${stab.statement ?? "—"}.`),
    mapping ? el("p", {}, `ArduSub ${mapping.era} cascade${mapping.exact ? "" : " (nearest feasible)"}: predicted NISE `
      + `${fmt(mapping.nise_predicted * 100, 3)} % (ArduSub defaults ${fmt(mapping.nise_defaults * 100, 3)} %).`) : null,
    (d.notes || []).length ? el("ul", {}, d.notes.map((n) => el("li", {}, n))) : null);
}

// A parameter file's values: "NAME VALUE" or "NAME,VALUE" lines, "#" comments (selfosc-mav backups, .parm).
function parseParm(text) {
  const values = {};
  for (const line of text.split(/\r?\n/)) {
    const m = line.replace(/#.*/, "").trim().match(/^([A-Za-z0-9_]+)[\s,]+([-+0-9.eE]+)$/);
    if (m) values[m[1]] = Number(m[2]);
  }
  return values;
}

// The URL of a backup: the run's file (GET /api/runs/{id}/files/{name}); a backup named "RUN/FILE" by the
// backups list is the file FILE of run RUN.
function backupUrl(name, files) {
  const base = baseName(name);
  const file = (files || []).find((f) => baseName(f.name) === base);
  if (file) return file.url;
  const parts = String(name).split("/");
  return parts.length === 2 ? `api/runs/${encodeURIComponent(parts[0])}/files/${encodeURIComponent(parts[1])}` : null;
}

async function backupValues(name, files) {
  const listed = state.backups.find((b) => baseName(b.name) === baseName(name));
  if (listed && listed.params && typeof listed.params === "object") return listed.params;
  const url = backupUrl(name, files) || (listed ? backupUrl(listed.name, []) : null);
  if (!url) return {};
  try {
    const response = await fetch(url, { cache: "no-store" });
    return response.ok ? parseParm(await response.text()) : {};
  } catch {
    return {};
  }
}

function paramsSection(r, files) {
  const planned = r.params_planned || {};
  const written = r.params_written || {};
  const names = [...new Set([...Object.keys(planned), ...Object.keys(written)])];
  const wasWritten = Object.keys(written).length > 0;
  const before = new Map(names.map((n) => [n, el("td", { class: "before" }, "—")]));
  const rows = names.map((n) => el("tr", {}, el("td", {}, n), before.get(n),
    el("td", {}, fmt(n in written ? written[n] : planned[n])),
    el("td", {}, n in (r.readback || {}) ? fmt(r.readback[n]) : "—")));
  if (r.backup) {
    backupValues(r.backup, files).then((old) => {
      for (const [n, cell] of before) if (n in old) cell.textContent = fmt(old[n]);
    });
  }
  return el("section", { class: "result-block", id: "result-params" },
    el("h3", {}, wasWritten ? "Parameters written (before → new)" : "Parameters the design asks for (not written)"),
    el("table", { class: "data" },
      el("thead", {}, el("tr", {}, ["parameter", "before", wasWritten ? "new" : "would be", "read back"].map((h) => el("th", {}, h)))),
      el("tbody", {}, rows)),
    r.backup ? el("p", {}, `Backup of the previous values: ${baseName(r.backup)} — Restore it from the table below to undo.`) : null);
}

function verificationSection(r, files) {
  const v = r.verification;
  const png = files.find((f) => f.kind === "plot" || f.kind === "png" || /\.png$/i.test(f.name));
  if (!v && !png) return null;
  const block = el("section", { class: "result-block", id: "result-verification" }, el("h3", {}, "Verification"));
  if (v) {
    block.append(el("p", {}, `Step of ${axisValue(r.axis, v.step)}: NISE ${fmt(v.nise * 100, 3)} % against the model function `
      + `(limit ${fmt(v.threshold * 100, 3)} %) — ${v.passed ? "PASSED" : "missed"}${v.reverted ? ", previous gains put back" : ""}.`));
    if ((v.time_s || []).length) {
      const canvas = el("canvas", { width: 900, height: 240, id: "verify-plot", "aria-label": "step response against the model function" });
      block.append(canvas);
      drawPlot(canvas, v.time_s, [
        { y: v.response, color: "#0b63c5", label: "vehicle", side: "left" },
        { y: v.model_response, color: "#2b8a3e", label: "model function", side: "left" },
      ], "t [s] (normalized step)");
    }
  }
  if (png) block.append(el("img", { src: png.url, alt: "the run's plot: oscillation, model and verification", class: "run-plot", id: "result-png" }));
  return block;
}

function notesSection(detail) {
  const notes = [...new Set([...(detail.notes || []), ...((detail.report && detail.report.notes) || [])])];
  const decisions = (detail.report && detail.report.decisions) || [];
  if (!notes.length && !decisions.length) return null;
  return el("section", { class: "result-block", id: "result-notes" },
    el("h3", {}, "Notes"),
    el("ul", {}, notes.map((n) => el("li", {}, n))),
    decisions.length ? el("details", {}, el("summary", {}, "Why: the identification's decisions"),
      el("ul", {}, decisions.map((d) => el("li", {}, `${d.rule}: ${d.outcome} — ${d.reason}`)))) : null);
}

function filesSection(files) {
  if (!files.length) return null;
  return el("p", { class: "files" }, "Files: ", files.map((f) => [el("a", { href: f.url, download: f.name }, f.name), " "]));
}

function renderResult(detail) {
  const files = detail.files || [];
  const [kind, text] = verdict(detail);
  $("result-panel").hidden = false;
  $("result-id").textContent = detail.id;
  $("result-verdict").textContent = text;
  $("result-verdict").dataset.state = kind;
  const r = detail.report;
  const axis = (r && r.axis) || detail.axis;
  const body = [];
  if (detail.error && detail.state !== "failed") body.push(el("p", { class: "error" }, detail.error));
  if (r) body.push(modelSection(r, axis), designSection(r), paramsSection(r, files), verificationSection({ ...r, axis }, files));
  body.push(notesSection(detail), filesSection(files));
  $("result-body").replaceChildren(...body.filter(Boolean));
}
