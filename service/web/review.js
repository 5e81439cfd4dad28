// The "Views" card (issue 17, item 4): each view of the job shown in the Result card,
// numbered from 1, with its tracked points, the reprojection RMS of its inliers (px),
// the mismatches the robust refit set aside, the robot's TCP pose (mm, and the rotation
// vector in degrees) and a thumbnail of its frame with the tracked points drawn.
// Ticked views and the track ids typed are left out by "re-solve"
// (POST /v1/calibrations/{id}/resolve); the new result is listed beside the job's own,
// which is kept. "redo" gathers a view again (POST .../views/{k}/redo: the robot moves
// to the view's planned pose, grabs, and every view is tracked again; the old frame is
// kept). Uses app.js's api(), headers(), showError(), esc(), fmt() and waitForJob().
const review = { job: null, urls: [] };
const THUMB_WIDTH = 160;

const fmtPose = (p) => (Array.isArray(p) && p.length === 6
  ? `[${p.slice(0, 3).map((v) => (1000 * v).toFixed(1)).join(", ")}] mm, ` +
    `[${p.slice(3).map((v) => (180 / Math.PI * v).toFixed(2)).join(", ")}] deg`
  : "—");

async function overlayUrl(jobId, view) {
  const path = `/v1/calibrations/${jobId}/views/${view}/overlay.png?width=${THUMB_WIDTH}`;
  const resp = await fetch(path, { headers: headers() }); // an <img> could not send the token
  if (!resp.ok) return null;
  const url = URL.createObjectURL(await resp.blob());
  review.urls.push(url);
  return url;
}

function showResolved(kept) {
  $("review-resolved").innerHTML = kept.map((k) =>
    `<li data-name="${esc(k.name)}">re-solve ${esc(k.name)}: views left out ` +
    `${esc(k.exclude_views.join(", ") || "none")}, tracks left out ` +
    `${esc(k.exclude_tracks.join(", ") || "none")}, method ${esc(k.method)}: ` +
    `<span class="badge ${k.verdict === "ok" ? "ok" : "bad"}">${esc(k.verdict)}</span></li>`).join("");
}

async function reviewJob(jobId) {
  review.job = jobId;
  for (const url of review.urls) URL.revokeObjectURL(url);
  review.urls = [];
  showError("review-error", null);
  let body;
  try {
    body = await api("GET", `/v1/calibrations/${jobId}/views`);
  } catch (err) {
    $("review-out").hidden = true;
    showError("review-error", err);
    return;
  }
  $("review-empty").hidden = true;
  $("review-out").hidden = false;
  $("review-job").textContent = `job ${jobId.slice(0, 8)}: ${body.views.length} views`;
  $("review-rows").innerHTML = body.views.map((v) =>
    `<tr data-view="${v.view}"><td><input type="checkbox" class="exclude-view" value="${v.view}"></td>` +
    `<td class="num">${v.view}</td><td><img class="view-thumb" alt="view ${v.view}" width="${THUMB_WIDTH}"></td>` +
    `<td class="num">${v.points}</td><td class="num rms">${fmt(v.rms_px, 3)}</td>` +
    `<td class="num">${v.outliers}</td><td>${esc(fmtPose(v.tcp_pose))}</td>` +
    `<td><button class="redo-view" data-view="${v.view}">redo (moves the robot)</button></td></tr>`).join("");
  for (const b of document.querySelectorAll("#review-rows button.redo-view")) {
    b.onclick = () => redoView(jobId, Number(b.dataset.view));
  }
  showResolved(body.resolved);
  for (const v of body.views) {
    const url = await overlayUrl(jobId, v.view);
    const img = document.querySelector(`#review-rows tr[data-view="${v.view}"] img`);
    if (url && img && review.job === jobId) img.src = url;
  }
}

async function resolveJob() {
  showError("review-error", null);
  const views = [...document.querySelectorAll("#review-rows input.exclude-view:checked")].map((c) => Number(c.value));
  const tracks = $("review-tracks").value.split(",").map((t) => t.trim()).filter(Boolean);
  $("review-resolve").disabled = true;
  try {
    await api("POST", `/v1/calibrations/${review.job}/resolve`, { exclude_views: views, exclude_tracks: tracks });
    showResolved((await api("GET", `/v1/calibrations/${review.job}/views`)).resolved);
  } catch (err) {
    showError("review-error", err);
  } finally {
    $("review-resolve").disabled = false;
  }
}

async function redoView(jobId, view) {
  if (!window.confirm(`move the robot to view ${view}'s pose again and grab a new frame?`)) return;
  showError("review-error", null);
  try {
    const redo = await api("POST", `/v1/calibrations/${jobId}/views/${view}/redo`);
    $("review-job").textContent = `job ${jobId.slice(0, 8)}: redoing view ${view}…`;
    const done = await waitForJob(redo.id);
    if (done.state !== "succeeded") throw new Error(`the redo of view ${view} ${done.state}: ${done.error}`);
    await reviewJob(jobId);
  } catch (err) {
    showError("review-error", err);
  }
}

$("review-resolve").onclick = resolveJob;
