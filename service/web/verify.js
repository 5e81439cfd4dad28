// motioncal operator page: check the shown calibration at new poses (verify) or against
// a short re-check run (drift). Plain JavaScript; uses app.js's api(), esc() and badge().
// app.js calls window.onResultShown(job) when a result is shown (its one hook).
"use strict";

const check = { job: null, running: null };

window.onResultShown = (job) => {
  check.job = job && job.result && job.result.verdict === "ok" ? job.id : null;
  $("check-job").textContent = check.job ? `job ${check.job.slice(0, 8)}` : "no checkable calibration shown";
  $("verify-button").disabled = $("drift-button").disabled = !check.job;
  $("verify-out").replaceChildren();
  $("drift-out").replaceChildren();
  showError("check-error", null);
};

function fixed(v, digits) {
  return v === null || v === undefined ? "—" : Number(v).toFixed(digits);
}

function rowsHtml(rows) {
  return rows.map((r) => `<tr>${r.map((c) => `<td>${esc(String(c))}</td>`).join("")}</tr>`).join("");
}

function showVerification(r) {
  if (!r.tests) return `<p>${esc(r.state)}${r.error ? `: ${esc(r.error)}` : ""}</p>`;
  const pose = r.camera_pose_error;
  const tests = Object.entries(r.tests).map(([name, t]) =>
    [name, `${fixed(t.chi2, 1)} / ${t.dof}`, Number(t.p_value).toPrecision(3), fixed(t.threshold, 1)]);
  return `<p>verification <span class="badge ${r.passed ? "ok" : "bad"}" id="verify-verdict">${esc(r.verdict)}</span>
    <span class="muted">${r.views} new views, ${r.points} points, false-alarm rate ${(100 * r.false_alarm_rate).toFixed(0)} %</span></p>
    <table class="rows" id="verify-errors"><tbody>${rowsHtml([
      ["prediction error (RMS)", `${fixed(r.rms_px, 3)} px`, `max ${fixed(r.max_px, 3)} px`],
      ["at the scene (RMS)", `${fixed(r.rms_mm, 3)} mm`, ""],
      ["camera pose error", `${fixed(pose.rotation_deg, 4)} deg`, `${fixed(pose.translation_mm, 3)} mm`],
      ["predicted 1-sigma", `${fixed(r.predicted_sigma_px, 3)} px`, `tracking ${fixed(r.tracking_sigma_px, 3)} px`],
    ])}</tbody></table>
    <table><thead><tr><th>test</th><th>chi2 / dof</th><th>p</th><th>fails above</th></tr></thead>
    <tbody>${rowsHtml(tests)}</tbody></table>`;
}

function showDrift(r) {
  if (!r.parameters) return `<p>${esc(r.state)}${r.error ? `: ${esc(r.error)}` : ""}</p>`;
  const params = r.parameters.map((p) =>
    [p.name, Number(p.stored).toPrecision(7), Number(p.change).toExponential(2), Number(p.sigma).toExponential(2), fixed(p.z, 2)]);
  const tests = Object.entries(r.tests).map(([name, t]) =>
    [name, `${fixed(t.chi2, 2)} / ${t.dof}`, Number(t.p_value).toPrecision(3), t.significant ? "significant" : "—"]);
  const shift = r.mount_position_change_mm;
  const where = shift.frame === "base" ? "in the cell (base frame)" : "on the tool";
  const xyz = (values, digits) => values.map((v) => fixed(v, digits)).join(", ");
  const rl = r.right_left_change;
  const rig = rl ? `<br><span class="muted" id="drift-right-left">T_right_left moved
    [${xyz(rl.translation_mm_xyz, 3)}] ± [${xyz(rl.sigma_translation_mm_xyz, 3)}] mm, turned
    [${xyz(rl.rotation_deg_xyz, 4)}] ± [${xyz(rl.sigma_rotation_deg_xyz, 4)}] deg (right camera frame)</span>` : "";
  return `<p>drift check <span class="badge ${r.verdict === "no_drift" ? "ok" : "bad"}" id="drift-verdict">${esc(r.verdict)}</span>
    <span class="muted">${r.views} re-check views; camera moved ${where}
    [${xyz(shift.xyz, 3)}] ± [${xyz(shift.sigma_xyz, 3)}] mm</span>${rig}</p>
    <table id="drift-params"><thead><tr><th>parameter</th><th>stored</th><th>change</th><th>1-sigma</th><th>z</th></tr></thead>
    <tbody>${rowsHtml(params)}</tbody></table>
    <table><thead><tr><th>block</th><th>chi2 / dof</th><th>p</th><th></th></tr></thead><tbody>${rowsHtml(tests)}</tbody></table>`;
}

// A check is a job of its own (POST .../verify or .../drift with wait: false): its
// re-check's events are followed on the check job's stream, the report read at its end
// (GET /v1/calibrations/{check}/check); the cancel button cancels the check job.
function checkProgress(kind, type, ev) {
  if (type === "pose_reached" || type === "frame_grabbed") {
    const what = type === "pose_reached" ? "pose reached" : "frame grabbed";
    $("check-state").textContent = `${kind}: view ${ev.index + 1} of ${ev.total}, ${what}`;
  } else if (type === "checked") {
    $("check-state").textContent = `${kind}: estimating…`;
  }
}

async function runCheck(kind) {
  if (!check.job) return;
  const views = Number($(kind === "verify" ? "verify-views" : "drift-views").value);
  const buttons = [$("verify-button"), $("drift-button")];
  for (const b of buttons) b.disabled = true;
  showError("check-error", null);
  $("check-state").textContent = `${kind}: moving to ${views} new poses…`;
  try {
    const job = await api("POST", `/v1/calibrations/${check.job}/${kind}`, { views, wait: false });
    check.running = job.id;
    $("check-cancel").hidden = false;
    await streamEvents(job.id, (type, ev) => checkProgress(kind, type, ev));
    const done = await api("GET", `/v1/calibrations/${job.id}`);
    if (done.state !== "succeeded" && done.state !== "dry_run") {
      throw new Error(`check job ${job.id.slice(0, 8)} ${done.state}${done.error ? `: ${done.error}` : ""}`);
    }
    const r = await api("GET", `/v1/calibrations/${job.id}/check`);
    if (kind === "verify") $("verify-out").innerHTML = showVerification(r);
    else $("drift-out").innerHTML = showDrift(r);
    $("check-state").textContent = "";
  } catch (err) {
    $("check-state").textContent = "";
    showError("check-error", err);
  } finally {
    check.running = null;
    $("check-cancel").hidden = true;
    for (const b of buttons) b.disabled = !check.job;
  }
}

$("verify-button").onclick = () => runCheck("verify");
$("drift-button").onclick = () => runCheck("drift");
$("check-cancel").onclick = async () => {
  if (!check.running) return;
  try {
    await api("POST", `/v1/calibrations/${check.running}/cancel`);
  } catch (err) {
    showError("check-error", err);
  }
};
