// motioncal operator page: plan, watch and judge a calibration. Plain JavaScript, no build.
// Talks only to the service's /v1 API. The token is kept for this tab's session
// (sessionStorage: gone when the tab closes), nowhere else.
"use strict";

const TOKEN_KEY = "motioncal.token";
const state = { token: sessionStorage.getItem(TOKEN_KEY), job: null, lastFrame: null, history: [], abort: null };
const $ = (id) => document.getElementById(id);

// An error shown next to the action that caused it; one the token caused is marked so
// that it is cleared once a valid token is in use.
function showError(id, err) {
  const el = $(id);
  el.textContent = err ? err.message || String(err) : "";
  if (err && err.auth) el.dataset.auth = "1";
  else delete el.dataset.auth;
}

function clearAuthErrors() {
  for (const el of document.querySelectorAll("[data-auth='1']")) {
    el.textContent = "";
    delete el.dataset.auth;
  }
}

// ----------------------------------------------------------------------------- HTTP

function headers(extra = {}) {
  const h = { ...extra };
  if (state.token) h.Authorization = `Bearer ${state.token}`;
  return h;
}

async function api(method, path, body) {
  const init = { method, headers: headers(body ? { "Content-Type": "application/json" } : {}) };
  if (body) init.body = JSON.stringify(body);
  const resp = await fetch(path, init);
  if (resp.status === 401 || resp.status === 403) {
    $("token-state").textContent = state.token ? "token refused" : "token needed";
    const err = new Error(`${method} ${path}: the service wants a valid token (${resp.status})`);
    err.auth = true;
    throw err;
  }
  const text = await resp.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = text; }
  if (!resp.ok) throw new Error(`${method} ${path}: ${resp.status} ${describe(data)}`);
  return data;
}

function describe(data) {
  if (data && Array.isArray(data.detail)) {
    return data.detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("; ");
  }
  if (data && data.detail) return String(data.detail);
  return typeof data === "string" ? data : JSON.stringify(data);
}

// Server-sent events over fetch, so that the Authorization header can be sent.
async function streamEvents(jobId, onEvent, signal) {
  const resp = await fetch(`/v1/calibrations/${jobId}/events`, { headers: headers(), signal });
  if (!resp.ok) throw new Error(`events: ${resp.status}`);
  const reader = resp.body.getReader();
  const decoder = new TextDecoder();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += decoder.decode(value, { stream: true }).replace(/\r\n/g, "\n");
    let cut;
    while ((cut = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, cut);
      buffer = buffer.slice(cut + 2);
      let type = "message";
      const data = [];
      for (const line of block.split("\n")) {
        if (line.startsWith("event:")) type = line.slice(6).trim();
        else if (line.startsWith("data:")) data.push(line.slice(5).trim());
      }
      if (!data.length) continue;
      let parsed = data.join("\n");
      try { parsed = JSON.parse(parsed); } catch { /* keep the text */ }
      onEvent(type, parsed);
      if (type === "end") return;
    }
  }
}

// ----------------------------------------------------------------------------- numbers

const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
const fmt = (x, digits = 4) => (typeof x === "number" && isFinite(x) ? x.toPrecision(digits) : "—");
const fmtArray = (a, digits = 4) => (Array.isArray(a) ? `[${a.map((v) => fmtArray(v, digits)).join(", ")}]` : fmt(a, digits));

function rodrigues(r) {
  const th = Math.hypot(r[0], r[1], r[2]);
  if (th < 1e-12) return [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  const [x, y, z] = r.map((v) => v / th);
  const c = Math.cos(th), s = Math.sin(th), C = 1 - c;
  return [
    [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
    [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
    [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
  ];
}
const matmulT = (A, B) => A.map((row, i) => B.map((_, j) => row.reduce((s, _v, k) => s + A[i][k] * B[j][k], 0)));

// Axis (unit, base frame) and angle of the rotation taking the start orientation to pose i.
function relativeAxis(R0, Ri) {
  const R = matmulT(Ri, R0); // Ri R0^T
  const angle = Math.acos(Math.max(-1, Math.min(1, (R[0][0] + R[1][1] + R[2][2] - 1) / 2)));
  const v = [R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1]];
  const n = Math.hypot(...v);
  return n < 1e-9 ? null : { axis: v.map((x) => x / n), angle };
}

function rotationAngleDeg(R1, R2) {
  const R = matmulT(R1, R2);
  const c = (R[0][0] + R[1][1] + R[2][2] - 1) / 2;
  return (Math.acos(Math.max(-1, Math.min(1, c))) * 180) / Math.PI;
}

// ----------------------------------------------------------------------------- badges

function badge(el, verdict) {
  el.textContent = verdict || "—";
  el.className = `badge ${verdict === "ok" || verdict === "succeeded" ? "ok" : verdict === "running" ? "warn" : "bad"}`;
}

// ----------------------------------------------------------------------------- devices

const answerClass = (answers) => (answers === null ? "warn" : answers ? "ok" : "bad");
const answerText = (answers) => (answers === null ? "not probed" : answers ? "yes" : "no");

// the plain list opens nothing; "refresh" asks for the probe (it opens each free device)
async function loadDevices(probe = false) {
  const rows = $("device-rows");
  try {
    const d = await api("GET", probe ? "/v1/devices?probe=true" : "/v1/devices");
    rows.innerHTML = "";
    for (const [kind, list, select] of [["robot", d.robots, $("robot")], ["camera", d.cameras, $("camera")]]) {
      select.innerHTML = "";
      for (const dev of list) {
        const tr = document.createElement("tr");
        tr.innerHTML = `<td>${kind}</td><td>${dev.name}</td><td>${dev.url}</td>` +
          `<td><span class="badge ${answerClass(dev.answers)}">${answerText(dev.answers)}</span>` +
          `${dev.error ? ` <span class="muted">${dev.error}</span>` : ""}</td><td>${dev.busy_with || ""}</td>`;
        rows.appendChild(tr);
        const opt = document.createElement("option");
        opt.value = dev.name;
        opt.textContent = dev.name;
        select.appendChild(opt);
      }
    }
    $("service-state").textContent = "connected";
    if (state.token) $("token-state").textContent = "in use (this tab's session)";
    clearAuthErrors();
  } catch (err) {
    rows.innerHTML = `<tr><td colspan="5" class="error" ${err.auth ? "data-auth='1'" : ""}>${esc(err.message)}</td></tr>`;
    if (err.auth) showError("token-error", err);
  }
}

// ----------------------------------------------------------------------------- plan

function calibrationRequest(dryRun) {
  return {
    robot: $("robot").value || null,
    camera: $("camera").value || null,
    method: $("method").value,
    dry_run: dryRun,
    plan: { n_views: Number($("views").value), scene_distance: Number($("scene-distance").value), ...planAccuracyFields() },
  };
}

async function waitForJob(id) {
  for (let i = 0; i < 600; i++) {
    const job = await api("GET", `/v1/calibrations/${id}`);
    if (!["queued", "running"].includes(job.state)) return job;
    await new Promise((r) => setTimeout(r, 200));
  }
  throw new Error(`job ${id} did not finish`);
}

async function planDryRun() {
  showError("plan-error", null);
  $("plan-button").disabled = true;
  try {
    const started = await api("POST", "/v1/calibrations", calibrationRequest(true));
    const job = await waitForJob(started.id);
    if (!job.plan) throw new Error(job.error || `the dry run ended ${job.state} without a plan`);
    await showPlan(job.plan, job);
    loadHistory();
  } catch (err) {
    showError("plan-error", err);
  } finally {
    $("plan-button").disabled = false;
  }
}

// The plan in operator terms (the service's presentation of it), the internals behind "details".
async function showPlan(plan, job, jobId) {
  $("plan-out").hidden = false;
  badge($("plan-verdict"), plan.verdict);
  const reasons = $("plan-reasons");
  reasons.innerHTML = "";
  const lines = [...(plan.reasons || [])];
  if (job && job.error) lines.push(`dry run: ${job.error}`);
  else if (job) lines.push(`dry run: ${job.state} (every pose checked for reachability, nothing moved)`);
  for (const r of lines) {
    const li = document.createElement("li");
    li.textContent = r;
    reasons.appendChild(li);
  }
  const id = job ? job.id : jobId;
  $("plan-summary").innerHTML = "";
  if (id) {
    try {
      const shown = await api("GET", `/v1/calibrations/${id}/presentation`);
      if (shown.plan) $("plan-summary").innerHTML = shown.plan.sections[0].rows.map((r) =>
        `<tr><th>${esc(r.name)}</th><td class="num">${fmtValue(r.value, r.unit)}</td><td>${r.unit === "-" ? "" : esc(r.unit)}</td>` +
        `<td class="muted">${esc(r.note)}</td></tr>`).join("");
    } catch (err) {
      showError("plan-error", err);
    }
  }
  const table = $("plan-predicted");
  table.innerHTML = `<tr><th>poses</th><td class="num">${plan.poses.length}</td></tr>`;
  for (const [k, v] of Object.entries(plan.predicted || {})) {
    const short = Array.isArray(v) && v.length <= 10 && v.every((x) => typeof x === "number");
    if (typeof v === "number" || short) {
      table.innerHTML += `<tr><th>${k}</th><td class="num">${fmtArray(v, 3)}</td></tr>`;
    }
  }
  drawPlan($("plot-top"), plan.poses, 0, 1);
  drawPlan($("plot-side"), plan.poses, 0, 2);
  showPlanAccuracy(plan); // plan_accuracy.js
}

function drawPlan(canvas, poses, a, b) {
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const pts = poses.map((p) => [p[a], p[b]]);
  const lo = [Math.min(...pts.map((p) => p[0])), Math.min(...pts.map((p) => p[1]))];
  const hi = [Math.max(...pts.map((p) => p[0])), Math.max(...pts.map((p) => p[1]))];
  const span = Math.max(hi[0] - lo[0], hi[1] - lo[1], 0.05) * 1.6;
  const mid = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2];
  const scale = Math.min(canvas.width, canvas.height) / span;
  const px = (p) => [canvas.width / 2 + (p[0] - mid[0]) * scale, canvas.height / 2 - (p[1] - mid[1]) * scale];
  const R0 = rodrigues(poses[0].slice(3));
  ctx.lineWidth = 1;
  poses.forEach((pose, i) => {
    if (i === 0) return;
    const rel = relativeAxis(R0, rodrigues(pose.slice(3)));
    if (!rel) return;
    const c = px([pose[a], pose[b]]);
    const L = 0.4 * span * scale * Math.min(1, rel.angle / 0.5);
    ctx.strokeStyle = "#c0392b";
    ctx.beginPath();
    ctx.moveTo(c[0] - rel.axis[a] * L, c[1] + rel.axis[b] * L);
    ctx.lineTo(c[0] + rel.axis[a] * L, c[1] - rel.axis[b] * L);
    ctx.stroke();
  });
  ctx.strokeStyle = "#8a93a3";
  ctx.beginPath();
  pts.forEach((p, i) => { const q = px(p); if (i) ctx.lineTo(q[0], q[1]); else ctx.moveTo(q[0], q[1]); });
  ctx.stroke();
  pts.forEach((p, i) => {
    const q = px(p);
    ctx.fillStyle = i === 0 ? "#2457c5" : "#1d2330";
    ctx.beginPath();
    ctx.arc(q[0], q[1], i === 0 ? 5 : 3.5, 0, 2 * Math.PI);
    ctx.fill();
    ctx.fillText(String(i + 1), q[0] + 5, q[1] - 5);
  });
  const axes = "xyz";
  ctx.fillStyle = "#677085";
  ctx.fillText(`${axes[a]} →   ${axes[b]} ↑   (${(span / 1.6 * 100).toFixed(0)} cm span)`, 6, canvas.height - 6);
}

// ----------------------------------------------------------------------------- run

function log(line) {
  const box = $("event-log");
  const div = document.createElement("div");
  div.textContent = line;
  box.appendChild(div);
  box.scrollTop = box.scrollHeight;
}

async function startRun() {
  showError("run-error", null);
  $("event-log").innerHTML = "";
  $("start-button").disabled = true;
  try {
    const job = await api("POST", "/v1/calibrations", calibrationRequest(false));
    state.job = job.id;
    $("run-job").textContent = `job ${job.id}: ${job.state}`;
    $("cancel-button").disabled = false;
    state.abort = new AbortController();
    await streamEvents(job.id, onRunEvent, state.abort.signal);
    const done = await api("GET", `/v1/calibrations/${job.id}`);
    finishRun(done);
  } catch (err) {
    if (err.name !== "AbortError") showError("run-error", err);
  } finally {
    $("start-button").disabled = false;
    $("cancel-button").disabled = true;
  }
}

function onRunEvent(type, ev) {
  if (type === "end") { log(`end: ${ev.state}`); return; }
  const where = ev.total ? ` (view ${ev.index + 1} of ${ev.total})` : "";
  log(`${type}${where}${ev.stage ? ` ${ev.stage}` : ""}${ev.error ? `: ${ev.error}` : ""}${ev.verdict ? `: ${ev.verdict}` : ""}`);
  if (ev.total) {
    const done = type === "frame_grabbed" ? ev.index + 1 : ev.index;
    $("run-progress").max = ev.total;
    $("run-progress").value = ev.stage === "solving" || type === "solved" ? ev.total : done;
    $("run-stage").textContent = `pose ${ev.index + 1} of ${ev.total}, ${ev.stage || type}`;
  }
  if (type === "plan" && ev.plan) showPlan(ev.plan, null, state.job);
  if (type === "frame_grabbed") showFrame(state.job, ev.index, null);
  if (type === "tracked") showTrackedPoints(state.job);
}

async function showFrame(jobId, index, points) {
  const resp = await fetch(`/v1/calibrations/${jobId}/frames/${index}?max_width=320`, { headers: headers() });
  if (!resp.ok) return;
  const bitmap = await createImageBitmap(await resp.blob());
  state.lastFrame = { jobId, index, bitmap };
  drawThumbnail(points);
}

function drawThumbnail(points) {
  const canvas = $("thumbnail");
  const ctx = canvas.getContext("2d");
  const f = state.lastFrame;
  if (!f) return;
  canvas.height = Math.round((canvas.width * f.bitmap.height) / f.bitmap.width);
  ctx.drawImage(f.bitmap, 0, 0, canvas.width, canvas.height);
  if (!points) return;
  const s = canvas.width / points.width;
  ctx.strokeStyle = "#00e676";
  for (const [u, v] of points.uv) {
    ctx.beginPath();
    ctx.arc(u * s, v * s, 2.5, 0, 2 * Math.PI);
    ctx.stroke();
  }
}

async function showTrackedPoints(jobId) {
  try {
    const obs = await api("GET", `/v1/calibrations/${jobId}/observations`);
    const f = state.lastFrame;
    if (!f || !obs.views || !obs.views[f.index]) return;
    const uv = Object.values(obs.views[f.index].points || {});
    drawThumbnail({ uv, width: obs.image_size[0] });
    log(`${uv.length} tracked points in the last view`);
  } catch (err) {
    log(`tracked points: ${err.message}`);
  }
}

async function cancelRun() {
  if (!state.job) return;
  try {
    await api("POST", `/v1/calibrations/${state.job}/cancel`);
    log("cancel requested");
  } catch (err) {
    showError("run-error", err);
  }
}

function finishRun(job) {
  $("run-job").textContent = `job ${job.id}: ${job.state}${job.error ? ` — ${job.error}` : ""}`;
  if (job.result) showResult(job);
  loadHistory();
}

// ----------------------------------------------------------------------------- result

const EXPORTS = ["json", "opencv", "camera_info", "urdf", "xacro", "depthai"];

const UNIT_DIGITS = { mm: 2, deg: 3, px: 2, s: 1 };

function fmtValue(v, unit) {
  if (v === null || v === undefined) return "—";
  if (typeof v === "string") return esc(v);
  if (Number.isInteger(v) && unit === "-") return String(v);
  return unit in UNIT_DIGITS ? v.toFixed(UNIT_DIGITS[unit]) : v.toPrecision(5);
}
const fmtSigma = (s) => (typeof s === "number" ? `± ${s.toPrecision(2)}` : "");

// One table per frame: the section's title names it; value and 1-sigma in the unit shown.
function sectionTables(sections) {
  return sections.map((s) =>
    `<div class="frame-title" data-key="${esc(s.key)}">${esc(s.title)}</div>` +
    (s.note ? `<p class="frame-note">${esc(s.note)}</p>` : "") +
    `<table class="rows" data-key="${esc(s.key)}"><thead><tr><th>parameter</th><th>value</th><th>1σ</th><th>unit</th><th>status</th></tr></thead><tbody>` +
    s.rows.map((r) => `<tr><td>${esc(r.name)}</td><td class="num">${fmtValue(r.value, r.unit)}</td>` +
      `<td class="num">${fmtSigma(r.sigma)}</td><td>${r.unit === "-" ? "" : esc(r.unit)}</td>` +
      `<td class="status ${esc(r.status)}">${r.status === "measured" ? "" : esc(r.status)}${r.note ? ` — ${esc(r.note)}` : ""}</td></tr>`).join("") +
    "</tbody></table>").join("");
}

function listItems(id, items) {
  $(id).innerHTML = items.map((t) => `<li>${esc(t)}</li>`).join("");
}

async function showResult(job) {
  showError("export-error", null);
  if (!job.result) { // a dry run or a failed run: no result to show, say so where the click was
    if (job.plan) await showPlan(job.plan, job);
    showError("history-error", new Error(`job ${job.id.slice(0, 8)} has no result (${job.dry_run ? "a dry run: its plan is shown above" : job.state}${job.error ? `: ${job.error}` : ""})`));
    return;
  }
  const result = job.result;
  $("result-empty").hidden = true;
  $("result-out").hidden = false;
  badge($("result-verdict"), result.verdict);
  $("result-method").textContent = `method ${result.method}, job ${job.id}`;
  let shown = null;
  try {
    shown = (await api("GET", `/v1/calibrations/${job.id}/presentation`)).result;
  } catch (err) {
    showError("export-error", err);
  }
  listItems("result-reasons", shown ? shown.reasons : result.reasons || []);
  listItems("result-warnings", shown ? shown.warnings.map((w) => `${w.code}: ${w.message}`) : result.warnings);
  const nWarnings = shown ? shown.warnings.length : result.warnings.length;
  const caveats = $("result-caveats"); // an ok with caveats is not a plain green ok
  caveats.hidden = !nWarnings;
  caveats.textContent = `${nWarnings} warning${nWarnings > 1 ? "s" : ""}: read them below`;
  $("result-params").innerHTML = shown ? sectionTables(shown.sections) : "";
  const ex = $("exports");
  ex.innerHTML = "export: ";
  for (const format of EXPORTS) {
    const b = document.createElement("button");
    b.textContent = format;
    b.dataset.format = format;
    b.onclick = () => download(job.id, format);
    ex.appendChild(b);
  }
  if (typeof showOakCard === "function") showOakCard(job); // service/web/oak.js
  if (window.showMount) window.showMount(job); // eye_to_hand.js: a fixed camera's card, easy_handeye
  loadReport(job.id);
  if (typeof reviewJob === "function") reviewJob(job.id); // the Views card (review.js)
  if (window.onResultShown) window.onResultShown(job); // verify.js
}

async function download(jobId, format) {
  const resp = await fetch(`/v1/calibrations/${jobId}/export?format=${format}`, { headers: headers() });
  if (!resp.ok) {
    const text = await resp.text();
    let body = text;
    try { body = JSON.parse(text || "{}"); } catch { /* keep the text */ }
    const err = new Error(`export ${format}: ${resp.status} ${describe(body)}`);
    err.auth = resp.status === 401 || resp.status === 403;
    showError("export-error", err);
    return;
  }
  showError("export-error", null);
  const name = (resp.headers.get("Content-Disposition") || "").match(/filename="([^"]+)"/);
  const url = URL.createObjectURL(await resp.blob());
  const a = document.createElement("a");
  a.href = url;
  a.download = name ? name[1] : `motioncal.${format}`;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

async function loadReport(jobId) {
  const box = $("report-plots");
  box.innerHTML = "<p class='muted'>report: loading plots…</p>";
  try {
    const report = await api("GET", `/v1/calibrations/${jobId}/report`);
    box.innerHTML = "";
    for (const plot of report.plots) {
      const resp = await fetch(plot.url, { headers: headers() });
      if (!resp.ok) continue;
      const img = document.createElement("img");
      img.alt = plot.title;
      img.title = plot.title;
      img.src = URL.createObjectURL(await resp.blob());
      box.appendChild(img);
    }
    if (!report.plots.length) box.innerHTML = "<p class='muted'>no plots for this result</p>";
  } catch (err) {
    box.innerHTML = `<p class="error">report: ${err.message}</p>`;
  }
}

// ----------------------------------------------------------------------------- history

async function loadHistory() {
  try {
    const list = await api("GET", "/v1/calibrations?limit=50");
    state.history = list.jobs;
    $("history-rows").innerHTML = list.jobs.map((j) =>
      `<tr data-id="${esc(j.id)}"><td><input type="checkbox" class="pick" value="${esc(j.id)}"></td><td>${esc(j.id.slice(0, 8))}</td>` +
      `<td>${new Date(j.created_at).toLocaleString()}</td><td>${esc(j.method || "")}</td><td class="num">${j.views ?? ""}</td>` +
      `<td>${esc([j.robot, j.camera].filter(Boolean).join(" + "))}</td><td>${esc(j.state)}${j.dry_run ? " (dry run)" : ""}</td>` +
      `<td>${j.verdict ? `<span class="badge ${j.verdict === "ok" ? "ok" : "bad"}">${esc(j.verdict)}</span>` : ""}</td>` +
      `<td><button class="open" data-id="${esc(j.id)}">open</button></td>` +
      `<td><button class="delete" data-id="${esc(j.id)}" ${["queued", "running"].includes(j.state) ? "disabled" : ""}>delete</button></td></tr>`).join("");
    for (const b of document.querySelectorAll("#history-rows button.open")) {
      b.onclick = async () => {
        showError("history-error", null);
        try { await showResult(await api("GET", `/v1/calibrations/${b.dataset.id}`)); } catch (err) { showError("history-error", err); }
      };
    }
    for (const b of document.querySelectorAll("#history-rows button.delete")) {
      b.onclick = () => deleteJob(b.dataset.id);
    }
    for (const c of document.querySelectorAll("#history-rows input.pick")) {
      c.onchange = () => { $("compare-button").disabled = document.querySelectorAll("#history-rows input.pick:checked").length !== 2; };
    }
    $("compare-button").disabled = true;
  } catch (err) {
    $("history-rows").innerHTML = "";
    showError("history-error", err);
  }
}

async function deleteJob(id) {
  if (!window.confirm(`delete job ${id.slice(0, 8)}, its frames and its result?`)) return;
  try {
    await api("DELETE", `/v1/calibrations/${id}`);
    showError("history-error", null);
    await loadHistory();
  } catch (err) {
    showError("history-error", err);
  }
}

// Two results side by side: every shared row with its difference and its significance
// (the difference over the combined 1-sigma), and the hand-eye rotation and translation
// between the two.
async function compareTwo() {
  showError("history-error", null);
  const out = $("compare-out");
  try {
    const ids = [...document.querySelectorAll("#history-rows input.pick:checked")].map((c) => c.value);
    const jobs = await Promise.all(ids.map((id) => api("GET", `/v1/calibrations/${id}`)));
    if (jobs.some((j) => !j.result || j.result.verdict !== "ok")) {
      throw new Error("both jobs need a result with verdict ok to compare");
    }
    const shown = await Promise.all(ids.map((id) => api("GET", `/v1/calibrations/${id}/presentation`)));
    const rowsOf = (p) => Object.fromEntries(p.result.sections.flatMap((s) => s.rows.map((r) => [`${s.key}|${r.name}`, { ...r, section: s.key }])));
    const [ra, rb] = shown.map(rowsOf);
    const signif = (d, a, b) => (typeof a.sigma === "number" && typeof b.sigma === "number" && (a.sigma || b.sigma) ? Math.abs(d) / Math.hypot(a.sigma, b.sigma) : null);
    const rows = [];
    for (const [key, a] of Object.entries(ra)) {
      const b = rb[key];
      if (!b || typeof a.value !== "number" || typeof b.value !== "number" || a.status === "measured") continue;
      const d = b.value - a.value;
      const z = signif(d, a, b);
      rows.push(`<tr><td>${esc(a.section)}</td><td>${esc(a.name)}</td><td class="num">${fmtValue(a.value, a.unit)}</td><td class="num">${fmtValue(b.value, b.unit)}</td>` +
        `<td class="num">${fmtValue(d, a.unit)}</td><td>${a.unit === "-" ? "" : esc(a.unit)}</td><td class="num">${z === null ? "" : `${z.toFixed(1)} σ`}</td></tr>`);
    }
    const [A, B] = jobs.map((j) => j.result.hand_eye);
    let drift = "";
    if (A && B) {
      const sa = ra["camera_tcp|rotation angle"], sb = rb["camera_tcp|rotation angle"];
      const angle = rotationAngleDeg(A.R_camera_tcp, B.R_camera_tcp);
      const zr = sa && sb ? signif(angle, sa, sb) : null;
      drift = `<p>hand-eye rotation between the two: <b id="compare-rotation">${angle.toFixed(3)} deg</b>` +
        `${zr === null ? "" : ` <span id="compare-rotation-significance">(${zr.toFixed(1)} σ)</span>`}`;
      if (A.t_camera_tcp && B.t_camera_tcp) {
        const d = [0, 1, 2].map((i) => 1000 * (B.t_camera_tcp[i] - A.t_camera_tcp[i]));
        const zs = ["x", "y", "z"].map((a, i) => signif(d[i], ra[`camera_tcp|${a}`], rb[`camera_tcp|${a}`]));
        const z = zs.every((v) => v !== null) ? Math.sqrt(zs.reduce((s, v) => s + v * v, 0) / 3) : null;
        drift += `; translation: <b id="compare-translation">${Math.hypot(...d).toFixed(2)} mm</b>` +
          `${z === null ? "" : ` <span id="compare-translation-significance">(${z.toFixed(1)} σ RMS over the axes)</span>`}`;
      }
      drift += ". Differences under 2 σ are within the two results' uncertainty.</p>";
    }
    out.innerHTML = `${drift}<table><thead><tr><th>frame</th><th>parameter</th><th>${esc(ids[0].slice(0, 8))}</th>` +
      `<th>${esc(ids[1].slice(0, 8))}</th><th>difference</th><th>unit</th><th>significance</th></tr></thead><tbody>${rows.join("")}</tbody></table>`;
  } catch (err) {
    out.innerHTML = "";
    showError("history-error", err);
  }
}

// ----------------------------------------------------------------------------- wiring

$("token-use").onclick = () => {
  state.token = $("token").value.trim() || null;
  $("token").value = "";
  if (state.token) sessionStorage.setItem(TOKEN_KEY, state.token);
  else sessionStorage.removeItem(TOKEN_KEY);
  $("token-state").textContent = state.token ? "set (this tab's session)" : "not set";
  showError("token-error", null);
  loadDevices();
  loadHistory();
};
if (state.token) $("token-state").textContent = "remembered for this tab's session";
$("devices-refresh").onclick = () => loadDevices(true);
$("plan-button").onclick = planDryRun;
$("start-button").onclick = startRun;
$("cancel-button").onclick = cancelRun;
$("history-refresh").onclick = loadHistory;
$("compare-button").onclick = compareTwo;
loadDevices();
loadHistory();
