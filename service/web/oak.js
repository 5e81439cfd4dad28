// motioncal operator page: a result over an OAK's own calibration. The depthai export
// over the device's factory calibration (a file the operator picks: what depthai's
// eepromToJson wrote), and the write of the result to the OAK's user area, confirmed
// first; each action's error next to it. Uses app.js's $, headers, describe, showError.
// The service: POST /v1/calibrations/{id}/export (body: the factory JSON) and
// POST /v1/calibrations/{id}/flash ({"confirm": true}), service/api/oak.py.
"use strict";

async function oakResponseError(what, resp) {
  const text = await resp.text();
  let body = text;
  try { body = JSON.parse(text || "{}"); } catch { /* keep the text */ }
  const detail = body && body.detail && Array.isArray(body.detail.reasons)
    ? `${body.detail.reasons.join("; ")}` : describe(body);
  const err = new Error(`${what}: ${resp.status} ${detail}`);
  err.auth = resp.status === 401 || resp.status === 403;
  return err;
}

async function oakExportOverFactory(jobId) {
  showError("oak-export-error", null);
  const file = $("oak-factory-file").files[0];
  if (!file) {
    showError("oak-export-error", new Error("pick the OAK's factory calibration (a depthai JSON file) first"));
    return;
  }
  const resp = await fetch(`/v1/calibrations/${jobId}/export?format=depthai`, {
    method: "POST",
    headers: headers({ "Content-Type": "application/json" }),
    body: await file.text(),
  });
  if (!resp.ok) {
    showError("oak-export-error", await oakResponseError("depthai over the factory calibration", resp));
    return;
  }
  const significant = resp.headers.get("X-Motioncal-Significant") || "none";
  $("oak-export-out").textContent = significant === "none"
    ? "no parameter differs from the factory's beyond 3 σ"
    : `differ from the factory's beyond 3 σ: ${significant}`;
  const name = (resp.headers.get("Content-Disposition") || "").match(/filename="([^"]+)"/);
  const url = URL.createObjectURL(await resp.blob());
  const a = document.createElement("a");
  a.href = url;
  a.download = name ? name[1] : "motioncal_depthai.json";
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

async function oakFlash(jobId) {
  showError("oak-flash-error", null);
  $("oak-flash-out").textContent = "";
  const ok = window.confirm(
    "Write this calibration to the OAK? Its current calibration is saved in the job's directory " +
    "first, only the user area is written, and the write is refused unless the checks pass.");
  if (!ok) return;
  const resp = await fetch(`/v1/calibrations/${jobId}/flash`, {
    method: "POST",
    headers: headers({ "Content-Type": "application/json" }),
    body: JSON.stringify({ confirm: true }),
  });
  if (!resp.ok) {
    showError("oak-flash-error", await oakResponseError("write to OAK", resp));
    return;
  }
  const out = await resp.json();
  const m = out.measured;
  $("oak-flash-out").textContent = `written (epipolar RMS ${m.epipolar_rms_px.toFixed(3)} px, ` +
    `baseline ${m.baseline_mm.toFixed(2)} mm, factory ${m.factory_baseline_mm.toFixed(2)} mm); ` +
    `the previous calibration is saved in ${out.before}`;
}

// The hook app.js calls once a result is shown.
function showOakCard(job) {
  const card = $("oak-card");
  const pinhole = job.result && job.result.intrinsics && job.result.intrinsics.K;
  card.hidden = !pinhole;
  for (const id of ["oak-export-error", "oak-flash-error"]) showError(id, null);
  $("oak-export-out").textContent = "";
  $("oak-flash-out").textContent = "";
  $("oak-export").onclick = () => oakExportOverFactory(job.id);
  $("oak-flash").onclick = () => oakFlash(job.id);
}
