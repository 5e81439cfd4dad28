// motioncal operator page: plan, watch and judge a calibration. Plain JavaScript, no build.
// Talks only to the service's /v1 API. The token lives in this tab's memory, nowhere else.
"use strict";

const state = { token: null, job: null, lastFrame: null, history: [], abort: null };
const $ = (id) => document.getElementById(id);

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
    throw new Error(`${method} ${path}: the service wants a valid token (${resp.status})`);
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
  } catch (err) {
    rows.innerHTML = `<tr><td colspan="5" class="error">${err.message}</td></tr>`;
  }
}

// ----------------------------------------------------------------------------- plan

function calibrationRequest(dryRun) {
  return {
    robot: $("robot").value || null,
    camera: $("camera").value || null,
    method: $("method").value,
    dry_run: dryRun,
    plan: { n_views: Number($("views").value), scene_distance: Number($("scene-distance").value) },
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
  $("plan-error").textContent = "";
  $("plan-button").disabled = true;
  try {
    const started = await api("POST", "/v1/calibrations", calibrationRequest(true));
    const job = await waitForJob(started.id);
    if (!job.plan) throw new Error(job.error || `the dry run ended ${job.state} without a plan`);
    showPlan(job.plan, job);
    loadHistory();
  } catch (err) {
    $("plan-error").textContent = err.message;
  } finally {
    $("plan-button").disabled = false;
  }
}

function showPlan(plan, job) {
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
  $("run-error").textContent = "";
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
    if (err.name !== "AbortError") $("run-error").textContent = err.message;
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
  if (type === "plan" && ev.plan) showPlan(ev.plan, null);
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
    $("run-error").textContent = err.message;
  }
}

function finishRun(job) {
  $("run-job").textContent = `job ${job.id}: ${job.state}${job.error ? ` — ${job.error}` : ""}`;
  if (job.result) showResult(job);
  loadHistory();
}

// ----------------------------------------------------------------------------- result

const EXPORTS = ["json", "opencv", "camera_info", "urdf", "xacro", "depthai"];

function paramRows(prefix, obj, sigmas, rows) {
  for (const [key, value] of Object.entries(obj || {})) {
    if (key === "uncertainty" || key === "model") continue;
    const name = prefix ? `${prefix}.${key}` : key;
    const sigma = sigmas && sigmas[key] !== undefined ? sigmas[key] : null;
    if (typeof value === "number" || (Array.isArray(value) && value.every((v) => typeof v === "number" || Array.isArray(v)))) {
      rows.push([name, value, sigma]);
    } else if (value && typeof value === "object" && !Array.isArray(value)) {
      paramRows(name, value, sigmas && typeof sigmas[key] === "object" ? sigmas[key] : value.uncertainty, rows);
    }
  }
}

function showResult(job) {
  const result = job.result;
  $("result-empty").hidden = true;
  $("result-out").hidden = false;
  badge($("result-verdict"), result.verdict);
  $("result-method").textContent = `method ${result.method}, job ${job.id}`;
  $("result-warnings").textContent = result.warnings.length ? `warnings: ${result.warnings.join(", ")}` : "";
  const rows = [];
  for (const part of ["intrinsics", "hand_eye"]) {
    if (result[part]) paramRows(part, result[part], result[part].uncertainty, rows);
  }
  const diag = result.diagnostics || {};
  for (const key of Object.keys(diag)) {
    if (/rms|verdict|converged|views|tracks/.test(key) && typeof diag[key] !== "object") rows.push([`diagnostics.${key}`, diag[key], null]);
  }
  $("result-params").innerHTML = rows.map(([n, v, s]) =>
    `<tr><td>${n}</td><td class="num">${typeof v === "number" ? fmt(v, 6) : Array.isArray(v) ? fmtArray(v, 5) : String(v)}</td>` +
    `<td class="num">${s === null || s === undefined ? "" : fmtArray(s, 3)}</td></tr>`).join("");
  const ex = $("exports");
  ex.innerHTML = "export: ";
  for (const format of EXPORTS) {
    const b = document.createElement("button");
    b.textContent = format;
    b.dataset.format = format;
    b.onclick = () => download(job.id, format);
    ex.appendChild(b);
  }
  loadReport(job.id);
}

async function download(jobId, format) {
  const resp = await fetch(`/v1/calibrations/${jobId}/export?format=${format}`, { headers: headers() });
  if (!resp.ok) {
    const text = await resp.text();
    $("run-error").textContent = `export ${format}: ${resp.status} ${describe(JSON.parse(text || "{}"))}`;
    return;
  }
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
      `<tr><td><input type="checkbox" class="pick" value="${j.id}"></td><td>${j.id.slice(0, 8)}</td>` +
      `<td>${new Date(j.created_at).toLocaleString()}</td><td>${j.state}${j.dry_run ? " (dry run)" : ""}</td>` +
      `<td>${j.verdict ? `<span class="badge ${j.verdict === "ok" ? "ok" : "bad"}">${j.verdict}</span>` : ""}</td>` +
      `<td><button class="open" data-id="${j.id}">open</button></td></tr>`).join("");
    for (const b of document.querySelectorAll("#history-rows button.open")) {
      b.onclick = async () => showResult(await api("GET", `/v1/calibrations/${b.dataset.id}`));
    }
    for (const c of document.querySelectorAll("#history-rows input.pick")) {
      c.onchange = () => { $("compare-button").disabled = document.querySelectorAll("#history-rows input.pick:checked").length !== 2; };
    }
  } catch (err) {
    $("history-rows").innerHTML = `<tr><td colspan="6" class="error">${err.message}</td></tr>`;
  }
}

async function compareTwo() {
  const ids = [...document.querySelectorAll("#history-rows input.pick:checked")].map((c) => c.value);
  const [a, b] = await Promise.all(ids.map((id) => api("GET", `/v1/calibrations/${id}`)));
  const out = $("compare-out");
  if (!a.result || !b.result || !a.result.intrinsics || !b.result.intrinsics) {
    out.innerHTML = "<p class='error'>both jobs need a result with estimates to compare</p>";
    return;
  }
  const rows = [];
  const ra = [], rb = [];
  paramRows("", { intrinsics: a.result.intrinsics, hand_eye: a.result.hand_eye }, null, ra);
  paramRows("", { intrinsics: b.result.intrinsics, hand_eye: b.result.hand_eye }, null, rb);
  const other = Object.fromEntries(rb.map(([n, v]) => [n, v]));
  for (const [name, va] of ra) {
    const vb = other[name];
    if (vb === undefined) continue;
    const diff = typeof va === "number" && typeof vb === "number" ? fmt(vb - va, 3) : "";
    rows.push(`<tr><td>${name}</td><td class="num">${fmtArray(va, 5)}</td><td class="num">${fmtArray(vb, 5)}</td><td class="num">${diff}</td></tr>`);
  }
  const Ra = a.result.hand_eye && a.result.hand_eye.R_camera_tcp;
  const Rb = b.result.hand_eye && b.result.hand_eye.R_camera_tcp;
  const drift = Ra && Rb ? `<p>hand-eye rotation between the two: <b id="compare-rotation">${rotationAngleDeg(Ra, Rb).toFixed(3)} deg</b></p>` : "";
  out.innerHTML = `${drift}<table><thead><tr><th>parameter</th><th>${a.id.slice(0, 8)}</th>` +
    `<th>${b.id.slice(0, 8)}</th><th>difference</th></tr></thead><tbody>${rows.join("")}</tbody></table>`;
}

// ----------------------------------------------------------------------------- wiring

$("token-use").onclick = () => {
  state.token = $("token").value.trim() || null;
  $("token").value = "";
  $("token-state").textContent = state.token ? "set (this tab only)" : "not set";
  loadDevices();
  loadHistory();
};
$("devices-refresh").onclick = () => loadDevices(true);
$("plan-button").onclick = planDryRun;
$("start-button").onclick = startRun;
$("cancel-button").onclick = cancelRun;
$("history-refresh").onclick = loadHistory;
$("compare-button").onclick = compareTwo;
loadDevices();
loadHistory();
