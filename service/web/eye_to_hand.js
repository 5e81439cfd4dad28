// Eye-to-hand on the operator's page (docs/eye_to_hand.md): a camera fixed in the cell.
// When the shown result is one (mount "fixed"), the card says so and where the camera is in
// the base frame (the result's "camera in base frame" table has every value with its 1-sigma);
// every result gets easy_handeye's YAML beside the other exports. Called from app.js's
// showResult with the job and the service's presentation of it.
"use strict";

function showMount(job) {
  const out = document.getElementById("mount-out");
  const result = job.result || {};
  const pose = result.mount === "fixed" ? result.base_camera : null;
  out.hidden = !pose;
  if (pose) {
    const t = pose.t_base_camera;
    const where = t ? ` at x ${(1000 * t[0]).toFixed(1)}, y ${(1000 * t[1]).toFixed(1)}, z ${(1000 * t[2]).toFixed(1)} mm` : "";
    document.getElementById("mount-text").textContent =
      `camera fixed in the cell (eye-to-hand)${where} in the base frame: the scene rode on the tool; ` +
      "the exports' joint is base_link -> camera";
  }
  const exports = document.getElementById("exports");
  if (exports && !exports.querySelector("button[data-format=easy_handeye]")) {
    const b = document.createElement("button");
    b.textContent = "easy_handeye";
    b.dataset.format = "easy_handeye";
    b.onclick = () => download(job.id, "easy_handeye");
    exports.appendChild(b);
  }
}

window.showMount = showMount;
